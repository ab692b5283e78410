"""The command line's errors and Ctrl-C across real processes: one line on stderr, the documented
exit status, nothing half-written left behind; Ctrl-C during `invoke --wait` cancels the goal."""

import getpass
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from service.client import Client
from service.logfile import info
from skills import read_demo
from skills.demo_io import example_demo_path
from tests.processes import ROOT, client_settings, free_endpoint, spawn, wait_for

ROBOT = "panda0"


class Child:
    """`cascade *args` with its stdout and stderr collected by threads, so a test can wait for a
    word and then send a signal."""

    def __init__(self, *args: str, env: dict | None = None):
        self.proc = subprocess.Popen([sys.executable, "-m", "tools.cli", *args], cwd=ROOT, text=True,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     env=None if env is None else {**os.environ, **env})
        self.out, self.err = [], []
        self._threads = [threading.Thread(target=self._pump, args=(s, into), daemon=True)
                         for s, into in ((self.proc.stdout, self.out), (self.proc.stderr, self.err))]
        for t in self._threads:
            t.start()

    def _pump(self, stream, into) -> None:
        for chunk in iter(lambda: stream.read(1), ""):
            into.append(chunk)

    @property
    def stdout(self) -> str:
        return "".join(self.out)

    @property
    def stderr(self) -> str:
        return "".join(self.err)

    def wait_for(self, word: str, timeout: float = 120.0, stream: str = "stdout") -> None:
        wait_for(lambda: word in getattr(self, stream) or self.proc.poll() is not None, timeout, 0.05, repr(word))
        assert word in getattr(self, stream), f"exited {self.proc.returncode} before {word!r}:\n" \
                                              f"{self.stdout[-2000:]}\n{self.stderr[-2000:]}"

    def interrupt(self, timeout: float = 60.0) -> int:
        self.proc.send_signal(signal.SIGINT)
        code = self.proc.wait(timeout)
        for t in self._threads:
            t.join(5)
        return code

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def assert_interrupted(child: Child, code: int, line: str = "interrupted") -> None:
    assert code == 130, child.stdout[-2000:] + child.stderr[-2000:]
    assert "Traceback" not in child.stderr and "KeyboardInterrupt" not in child.stderr
    assert child.stderr.replace("\r", "\n").rstrip("\n").splitlines()[-1] == line


def leftovers(folder) -> list:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if "partial" in p.name or
                  p.name.startswith(".incoming"))


def test_ctrl_c_during_train_is_one_line_exit_130_and_stores_nothing(tmp_path):
    store = tmp_path / "store"
    child = Child("train", str(example_demo_path()), "--name", "pick", "--store", str(store), "--epochs", "1000000")
    try:
        child.wait_for("train ours", stream="stderr")
        time.sleep(0.5)                                   # in the epochs, not in the set-up
        assert_interrupted(child, child.interrupt())
    finally:
        child.kill()
    assert not (store / "pick" / "1").exists() and leftovers(tmp_path) == []


@pytest.mark.parametrize("after_s", [1.0, 2.0])
def test_ctrl_c_while_numba_compiles_the_training_kernels_is_one_line_exit_130(tmp_path, after_s):
    """A fresh machine has no numba cache: the first epoch compiles the kernels for seconds, and
    an interrupt inside numba's compiler would break them (skills/snds_kernels.py _run)."""
    store = tmp_path / "store"
    child = Child("train", str(example_demo_path()), "--name", "pick", "--store", str(store), "--epochs", "1000000",
                  env={"NUMBA_CACHE_DIR": str(tmp_path / "numba")})
    try:
        child.wait_for("train ours", stream="stderr")
        time.sleep(after_s)
        assert_interrupted(child, child.interrupt())
    finally:
        child.kill()
    assert not (store / "pick" / "1").exists() and leftovers(tmp_path) == []


def test_ctrl_c_during_the_demo_keeps_the_recorded_demo_whole_and_nothing_half_written(tmp_path):
    out = tmp_path / "demo"
    child = Child("demo", "--out", str(out))
    try:
        child.wait_for("training    ours")
        assert_interrupted(child, child.interrupt())
    finally:
        child.kill()
    assert "Traceback" not in child.stdout
    assert read_demo(out / "demos" / "ketchup.hdf5").frames > 100     # whole: it reads
    assert not (out / "store" / "ketchup" / "1").exists() and leftovers(out) == []


@pytest.fixture(scope="module")
def service(pick_store, tmp_path_factory):
    """A service with `pick` and a lockstep mock driver at 20 Hz (a goal takes several seconds)."""
    tmp = tmp_path_factory.mktemp("cli-service")
    endpoint = free_endpoint()
    with spawn("serve", "--robot", ROBOT, "--store", str(pick_store), "--log-dir", str(tmp / "logs"),
               "--listen", endpoint, log=tmp / "serve.log"), \
            spawn("driver", "--kind", "mock", "--robot", ROBOT, "--lockstep", "--rate", "20", "--connect", endpoint,
                  log=tmp / "driver.log"), \
            Client(client_settings(endpoint)) as client:
        wait_for(lambda: client.ready(), 60, 0.1, "service and driver")
        yield {"endpoint": endpoint, "client": client, "logs": tmp / "logs"}


def test_ctrl_c_during_invoke_wait_cancels_the_goal(service):
    child = Child("invoke", "pick", "--robot", ROBOT, "--wait", "--connect", service["endpoint"])
    try:
        child.wait_for("running")
        goal_id = child.stdout.split()[1].rstrip(":")
        assert_interrupted(child, child.interrupt(), f"interrupted: goal {goal_id} canceled")
    finally:
        child.kill()
    client = service["client"]
    wait_for(lambda: all(not s.goal_id or s.state in ("canceled", "succeeded", "aborted") for s in client.status()),
             20, 0.1, "the goal to end")
    (log,) = service["logs"].glob(f"*{goal_id}*.mcap")
    wait_for(lambda: info(log).goals and info(log).goals[-1].state == "canceled", 20, 0.1, "the canceled status")
    # who stopped it: the user, host and process of the invoke
    assert info(log).goals[-1].reason == f"canceled on request by {getpass.getuser()}@{socket.gethostname()} " \
                                         f"pid {child.proc.pid}"


def test_cancel_says_who_asked_as_the_operator_names_themselves(service):
    # A goal here takes ~2.6 s, about what a command's imports take on a loaded host: the command
    # is started first and told its arguments once the goal runs.
    cancel = subprocess.Popen([sys.executable, "-c", "import sys, tools.cli.cancel, service.client; "
                               "from tools.cli import main; sys.exit(main(sys.stdin.readline().split()))"],
                              cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    client = service["client"]
    goal = client.invoke("pick", ROBOT)
    out, err = cancel.communicate(f"cancel {goal.goal_id} --by night_shift --connect {service['endpoint']}\n", 60)
    assert cancel.returncode == 0 and out == f"canceled {goal.goal_id}\n", err
    final = client.wait(goal, 30)
    assert (final.state, final.reason) == ("canceled", "canceled on request by night_shift")


def test_cancel_of_no_such_goal_is_the_services_not_found_with_exit_3(service):
    done = subprocess.run([sys.executable, "-m", "tools.cli", "cancel", "nosuchgoal", "--connect", service["endpoint"]],
                          cwd=ROOT, capture_output=True, text=True, check=False, timeout=60)
    assert done.returncode == 3, done.stdout + done.stderr
    assert done.stderr.startswith("error [NOT_FOUND]: ") and "nosuchgoal" in done.stderr
    assert done.stderr.count("\n") == 1 and done.stdout == ""


def test_cancel_with_no_service_behind_the_router_is_unavailable_not_not_found(tmp_path):
    # Only a goal's own robot answers a cancel: no answer at all read as "no such goal" (exit 3),
    # which an operator takes for "it ended", while nothing was there to ask.
    endpoint = free_endpoint()
    with spawn("router", "--listen", endpoint, log=tmp_path / "router.log"):
        wait_for(lambda: listening(endpoint), 20, 0.1, "the router")
        done = cascade("cancel", "somegoal", "--connect", endpoint)
    assert done.returncode == 9, done.stdout + done.stderr
    assert done.stderr.startswith("error [UNAVAILABLE]: no service answers") and done.stderr.count("\n") == 1


def test_invoke_of_no_such_skill_is_the_services_not_found_with_exit_3(service):
    done = subprocess.run([sys.executable, "-m", "tools.cli", "invoke", "nothing", "--robot", ROBOT,
                           "--connect", service["endpoint"]],
                          cwd=ROOT, capture_output=True, text=True, check=False, timeout=60)
    assert done.returncode == 3 and done.stderr.startswith("error [NOT_FOUND]: "), done.stdout + done.stderr


def test_nothing_listening_is_unavailable_with_exit_9():
    # side by side: each waits out the command line's connect timeout
    running = [subprocess.Popen([sys.executable, "-m", "tools.cli", *verb, "--connect", free_endpoint()], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
               for verb in (("status",), ("invoke", "pick", "--robot", ROBOT))]
    for proc in running:
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 9, out + err
        assert err.startswith("error [Unavailable]: nothing answered at tcp/127.0.0.1:")
        assert err.count("\n") == 1


@pytest.mark.parametrize("verb", [("sim", "--robot", ROBOT), ("driver", "--kind", "mock", "--robot", ROBOT)])
def test_ctrl_c_while_a_driver_waits_for_its_router_is_one_line_exit_130(verb):
    # A driver waits for the router at --connect for ever; the wait is inside Zenoh's Rust code,
    # where a signal handler cannot run on the thread that waits.
    child = Child(*verb, "--connect", free_endpoint())
    try:
        time.sleep(3.0)       # started, and waiting
        assert child.proc.poll() is None, child.stderr
        assert_interrupted(child, child.interrupt(timeout=10))
    finally:
        child.kill()


def listening(endpoint: str) -> bool:
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    try:
        socket.create_connection((host, int(port)), timeout=1).close()
        return True
    except OSError:
        return False


def test_a_port_in_use_is_an_io_error_with_exit_11_that_names_it(tmp_path):
    endpoint = free_endpoint()
    with spawn("router", "--listen", endpoint, log=tmp_path / "router.log"):
        wait_for(lambda: listening(endpoint), 20, 0.1, "the router")
        done = subprocess.run([sys.executable, "-m", "tools.cli", "router", "--listen", endpoint],
                              cwd=ROOT, capture_output=True, text=True, check=False, timeout=60)
    assert done.returncode == 11, done.stdout + done.stderr
    assert done.stderr.startswith(f"error [IOError]: cannot listen on {endpoint}: Address already in use")
    assert done.stderr.count("\n") == 1


@pytest.mark.parametrize("under, said", [("", "not a directory"), ("sub", "is a file, not a folder")])
def test_a_store_that_is_a_file_is_refused_at_start_with_exit_2(tmp_path, under, said):
    (tmp_path / "store").write_text("not a store")
    store = tmp_path / "store" / under if under else tmp_path / "store"     # under a file: it could never be made
    done = subprocess.run([sys.executable, "-m", "tools.cli", "serve", "--robot", ROBOT, "--store", str(store),
                           "--log-dir", str(tmp_path / "logs"), "--listen", free_endpoint()],
                          cwd=ROOT, capture_output=True, text=True, check=False, timeout=60)
    assert done.returncode == 2, done.stdout + done.stderr
    assert done.stderr.startswith(f"error [InvalidArgument]: store {store}: ") and said in done.stderr
    assert (tmp_path / "store").read_text() == "not a store" and not (tmp_path / "logs").exists()


def cascade(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          check=False, timeout=60)


def test_mode_with_a_router_but_no_driver_is_unavailable_with_exit_9(tmp_path):
    endpoint = free_endpoint()
    with spawn("router", "--listen", endpoint, log=tmp_path / "router.log"):
        wait_for(lambda: listening(endpoint), 20, 0.1, "the router")
        done = cascade("mode", "--robot", ROBOT, "activate", "--timeout", "1", "--connect", endpoint)
    assert done.returncode == 9, done.stdout + done.stderr
    assert done.stderr.startswith(f"error [Unavailable]: no driver answered on cascade/v1/{ROBOT}/driver/mode")
    assert done.stderr.count("\n") == 1 and done.stdout == ""


def test_mode_with_a_driver_that_does_not_answer_in_time_is_a_timeout_with_exit_12():
    # A Franka's recover may take the query's whole timeout: Zenoh then replies b"Timeout" itself,
    # which was decoded as the driver's ErrorReply ("JSON is malformed", exit 2).
    from robots.protocol import keys
    from robots.protocol.session import ZenohSettings, open_session

    endpoint = free_endpoint()
    with open_session(ZenohSettings("router", listen=(endpoint,))) as session:
        held = []
        queryable = session.declare_queryable(keys.robot_key(ROBOT, keys.DRIVER_MODE), held.append)   # never answers
        done = cascade("mode", "--robot", ROBOT, "recover", "--timeout", "1", "--connect", endpoint)
        queryable.undeclare()
    assert done.returncode == 12, done.stdout + done.stderr
    assert done.stderr.startswith(f"error [TIMEOUT]: {ROBOT}: cascade/v1/{ROBOT}/driver/mode: Timeout")
    assert held and done.stderr.count("\n") == 1


@pytest.mark.parametrize("verb", [("franka-sim", "--host", "10.0.0.1"),
                                  ("driver-check", "--robot", ROBOT, "--duration", "0")])
def test_a_bad_flag_of_franka_sim_or_driver_check_is_invalid_argument_with_exit_2(verb):
    done = cascade(*verb)
    assert done.returncode == 2, done.stdout + done.stderr
    assert done.stderr.startswith("error [InvalidArgument]: ") and done.stderr.count("\n") == 1


def test_a_driver_that_cannot_be_configured_at_start_is_invalid_state_with_exit_10(tmp_path):
    # A configure hook that fails is a fault neither the sim nor franky-sim produces on demand:
    # the mock driver with its hook broken, run by the same code as `cascade driver`.
    from robots.driver import DriverError
    from robots.mock.driver import MockDriver
    from tools.cli import parser
    from tools.cli.errors import exit_status
    from tools.cli.node_runner import serve

    class Unconfigurable(MockDriver):
        def _on_configure(self) -> None:
            raise OSError("the URDF cannot be read")

    endpoint = free_endpoint()
    args = parser(["driver"]).parse_args(["driver", "--kind", "mock", "--robot", ROBOT, "--connect", endpoint])
    driver = Unconfigurable()
    with spawn("router", "--listen", endpoint, log=tmp_path / "router.log"):
        wait_for(lambda: listening(endpoint), 20, 0.1, "the router")
        with pytest.raises(DriverError, match="configure failed: OSError: the URDF cannot be read") as refused:
            serve(lambda: driver, args)
    assert exit_status(refused.value.code) == 10 and driver.mode == "unconfigured"


def test_a_user_config_with_its_own_connect_timeout_and_no_router_is_unreachable(tmp_path):
    from robots.errors import Unreachable
    from robots.protocol.session import ZenohSettings, open_session

    config = tmp_path / "client.json5"
    config.write_text('{mode: "client", connect: {endpoints: ["%s"], timeout_ms: 300}, '
                      'scouting: {multicast: {enabled: false}, gossip: {enabled: false}}}' % free_endpoint())
    with pytest.raises(Unreachable, match=r"nothing answered at .*client\.json5: is `cascade serve`"):
        open_session(ZenohSettings(config_file=str(config)))


@pytest.mark.parametrize("verb", [("mode", "--robot", ROBOT, "--timeout", "inf"),
                                  ("driver-check", "--robot", ROBOT, "--wait", "inf"),
                                  ("invoke", "pick", "--robot", ROBOT, "--wait", "--timeout", "nan"),
                                  ("driver", "--kind", "mock", "--robot", ROBOT, "--lockstep-timeout", "-1"),
                                  ("driver", "--kind", "mock", "--robot", ROBOT, "--command-window", "inf")])
def test_a_time_flag_that_is_not_a_time_is_invalid_argument_before_any_connection(verb):
    done = cascade(*verb, "--connect", "tcp/127.0.0.1:1")
    assert done.returncode == 2, done.stdout + done.stderr
    assert done.stderr.startswith("error [InvalidArgument]: --") and "must be a number of seconds in (0," in done.stderr


@pytest.mark.parametrize("verb, says", [(("invoke", "pick", "--robot", "a/b"), "robot id 'a/b'"),
                                        (("invoke", "pick", "--robot", "*"), "robot id '*'"),
                                        (("invoke", "pi*ck", "--robot", ROBOT), "skill name 'pi*ck'"),
                                        (("cancel", "x/y"), "goal id 'x/y'"),
                                        (("invoke", "pick", "--robot", ROBOT, "--version", "-1"), "--version -1"),
                                        (("invoke", "pick", "--robot", ROBOT, "--timeout", "5"), "--timeout: only with --wait")])
def test_an_id_that_is_no_id_is_invalid_argument_before_any_connection(verb, says):
    # With no service up these were exit 9, "no service", or hung past 8 s.
    done = cascade(*verb, "--connect", "tcp/127.0.0.1:1")
    assert done.returncode == 2 and done.stderr.startswith(f"error [InvalidArgument]: {says}"), done.stderr


def test_a_from_robot_flag_of_0_is_still_refused_for_an_expert_recording(tmp_path):
    done = cascade("record", "--task", "ketchup", "--out", str(tmp_path / "x.hdf5"), "--wait", "0")
    assert done.returncode == 2 and "--wait: only with --from-robot" in done.stderr, done.stderr
    assert not (tmp_path / "x.hdf5").exists()


def test_an_expert_recording_with_a_negative_seed_is_refused_before_any_scene(tmp_path):
    done = cascade("record", "--task", "ketchup", "--out", str(tmp_path / "x.hdf5"), "--seed", "-1")
    assert done.returncode == 2 and done.stderr == "error [InvalidArgument]: --seed -1: use an integer from 0 to " \
                                                   "4294967295\n", done.stderr


@pytest.mark.parametrize("module", ["tools", "tools.cli"])
@pytest.mark.parametrize("after_s", [0.15, 0.4])
def test_ctrl_c_while_cascade_is_still_starting_is_one_line_exit_130(after_s, module):
    # `cascade` imports numpy and scipy before any verb runs (its error vocabulary): a Ctrl-C in
    # that second printed Python's traceback and the process died of SIGINT. `python -m
    # tools.cli` did so still: it imports the package before its __main__ can set a handler.
    proc = subprocess.Popen([sys.executable, "-m", module, "status", "--connect", free_endpoint()], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(after_s)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == "interrupted"
