"""The Python snippets of the README and of docs/protocol.md run as written, each in a fresh
interpreter in a folder prepared as the README says: `store/pick` trained (`cascade train DEMO
--name pick --store store`), and, for a snippet that talks to the service, `cascade serve` and
`cascade sim --lockstep` running.

The one liberty taken: the service listens on a free loopback port rather than 7447 (which
another test or a user's service may hold), so the documents' endpoint literal is replaced by it.
The README's exit-status table is checked against tools/cli/errors.py too, and
docs/protocol.md's message tables against robots/protocol/messages.py."""

import ast
import re
import subprocess
import sys

import msgspec
import pytest

from robots.protocol import messages as m
from service.client import Client
from skills import TrainConfig, learn, read_demo
from tests.processes import ROOT, client_settings, free_endpoint, spawn, wait_for
from tools.cli.errors import STATUSES

README = ROOT / "README.md"
PROTOCOL = ROOT / "docs" / "protocol.md"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
SNIPPET_TIMEOUT_S = 120
EPOCHS = 2000           # enough for the ketchup scene's three subgoals in the lockstep sim


def snippets_of(doc) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", doc.read_text(), flags=re.DOTALL | re.MULTILINE)


def python_snippets() -> list[str]:
    return snippets_of(README) + snippets_of(PROTOCOL)


def needs_service(code: str) -> bool:
    return DEFAULT_ENDPOINT in code


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """The folder a user runs the snippets in: `store/pick` as `cascade record --task ketchup` and
    `cascade train demos/ketchup.hdf5 --name pick --store store` leave it (fewer epochs)."""
    from robots.pybullet_panda.expert import record_demo

    work = tmp_path_factory.mktemp("readme")
    demo = record_demo("ketchup", 0)
    assert demo.success
    demo_file = demo.save(work / "ketchup.hdf5")
    learn.save(learn.train(read_demo(demo_file), TrainConfig(epochs=EPOCHS)), work / "store", "pick",
               demo_file=demo_file)
    return work


@pytest.fixture(scope="module")
def service(workdir):
    """`cascade serve --robot panda0 --store store --log-dir logs` and `cascade sim --robot panda0
    --task ketchup` (lockstep, so the goal runs as fast as the machine allows)."""
    endpoint = free_endpoint()
    with spawn("serve", "--robot", "panda0", "--store", str(workdir / "store"), "--log-dir", str(workdir / "logs"),
               "--listen", endpoint, log=workdir / "serve.log"), \
            spawn("sim", "--robot", "panda0", "--task", "ketchup", "--lockstep", "--connect", endpoint,
                  log=workdir / "sim.log"), \
            Client(client_settings(endpoint)) as client:
        wait_for(lambda: client.ready(), 60, 0.2, "service and sim")
        yield endpoint


def test_the_documents_have_the_snippets_this_test_prepares_for():
    snippets = python_snippets()
    assert len(snippets) >= 4 and sum(map(needs_service, snippets)) >= 2
    assert all(DEFAULT_ENDPOINT in s for s in snippets if "Client(" in s)


def test_the_protocol_snippet_needs_only_zenoh_and_json():
    """docs/protocol.md's promise: a client need not import this project."""
    code, = snippets_of(PROTOCOL)
    imported = {alias.name.split(".")[0] for node in ast.walk(ast.parse(code))
                if isinstance(node, (ast.Import, ast.ImportFrom))
                for alias in (node.names if isinstance(node, ast.Import) else [ast.alias(node.module)])}
    assert imported == {"json", "queue", "zenoh"}


@pytest.mark.parametrize("index", range(len(python_snippets())))
def test_readme_snippet_runs_as_written(index, workdir, request):
    code = python_snippets()[index]
    if needs_service(code):
        code = code.replace(DEFAULT_ENDPOINT, request.getfixturevalue("service"))
    done = subprocess.run([sys.executable, "-c", code], cwd=workdir, capture_output=True, text=True, check=False,
                          timeout=SNIPPET_TIMEOUT_S)
    assert done.returncode == 0, f"README snippet {index + 1}:\n{code}\n--- stdout\n{done.stdout[-3000:]}\n" \
                                 f"--- stderr\n{done.stderr[-3000:]}"
    if needs_service(code):
        assert done.stdout.rstrip().splitlines()[-1].startswith("succeeded"), done.stdout[-3000:]
    if "no-such-skill" in code:
        assert "refused: True NOT_FOUND" in done.stdout, done.stdout[-3000:]


def test_the_readme_exit_table_is_the_one_the_command_line_uses():
    rows = re.findall(r"^\| ([\d, ]+) \| [^|]+ \|([^|]*)\|$", README.read_text(), flags=re.MULTILINE)
    table = {int(n): set(re.findall(r"`([A-Za-z_]+)`", codes)) for first, codes in rows
             for n in first.split(",")}
    expected = {status: set(codes) for status, _, codes in STATUSES if status}
    assert table == expected


@pytest.mark.parametrize("message", [m.InvokeRequest, m.CancelRequest, m.GoalAccepted, m.ErrorReply, m.GoalStatus,
                                     m.SkillList])
def test_the_protocol_document_lists_every_field_of_a_message(message):
    assert _documented_fields(message.__name__) == [f.name for f in msgspec.structs.fields(message)]


def test_the_protocol_document_lists_only_real_fields_of_the_service_status():
    fields = {f.name for f in msgspec.structs.fields(m.ServiceStatus)}
    documented = [name for cell in _documented_fields("ServiceStatus") for name in cell.split(", ")]
    assert documented and set(documented) <= fields


def _documented_fields(message: str) -> list[str]:
    """The first column of the table under `### `message`` in docs/protocol.md."""
    section = PROTOCOL.read_text().split(f"### `{message}`\n", 1)[1].split("\n### ", 1)[0]
    return [cell.replace("`", "") for cell in re.findall(r"^\| (`[^|]+`) \|", section, flags=re.MULTILINE)]
