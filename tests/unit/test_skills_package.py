"""The skills package's names, imported when first used: a light module costs no learning stack."""

import subprocess
import sys

import skills


def test_every_public_name_resolves_and_segment_and_waypoints_are_the_functions():
    import skills.learn      # noqa: F401  imports the modules `segment` and `waypoints` name too

    for name in skills.__all__:
        assert getattr(skills, name) is not None, name
    assert callable(skills.segment) and callable(skills.waypoints)
    from skills import segment, waypoints

    assert segment.__module__ == "skills.segment" and waypoints.__module__ == "skills.waypoints"


def test_the_strict_yaml_reader_and_the_errors_import_without_scipy_h5py_or_torch():
    # The role table of a security profile is read through skills.config by every driver.
    code = ("import sys, skills.config, skills.errors, robots.protocol.security; "
            "print(sorted(m for m in ('scipy', 'h5py', 'torch', 'numba') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out
