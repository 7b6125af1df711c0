"""The image works as installed: a wheel in a fresh virtualenv, run from outside the checkout.

The Docker image runs ``pip install .`` (non-editable), so the processes must find the shipped
configuration as package data, not through the checkout. This builds the wheel from a copy of
exactly what the Dockerfile copies, installs it into a new virtualenv in ``tmp_path`` (the
dependencies come from this test's environment through a ``.pth`` path entry, so nothing is
downloaded but the build backend), and runs a short lock-step run of the installed ``vcmrig``
commands from a directory outside the checkout.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest
from vcmrig.runtime import messages as m

from tests.runtime.rtstack import Stack
from tests.support.procs import ROOT, Proc, wait_until

pytestmark = pytest.mark.integration

STEPS = 200


def _run(argv: list[str], cwd: Path, env: dict[str, str] | None = None) -> str:
    res = subprocess.run(
        argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=180, check=False
    )
    assert res.returncode == 0, f"{argv}: rc {res.returncode}\n{res.stdout}\n{res.stderr}"
    return res.stdout


def _install_wheel(tmp: Path) -> Path:
    """Build the wheel from the Docker build context and install it into a fresh venv."""
    src = tmp / "context"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):  # the Dockerfile's COPY lines
        shutil.copy2(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "*.pyc")
    for name in ("services", "config"):
        shutil.copytree(ROOT / name, src / name, symlinks=True, ignore=ignore)
    dist = tmp / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(src)], tmp)
    (wheel,) = dist.glob("vcmrig-*.whl")
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp)
    py = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
          "--no-index", str(wheel)], tmp)  # fmt: skip
    # the dependencies: this environment's site-packages as a plain path entry (its .pth files,
    # among them the editable install of the checkout, are not processed)
    where = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    purelib = Path(_run([str(py), "-c", where], tmp).strip())
    (purelib / "_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return venv


def _clean_env(venv: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("VCMRIG_")}
    for k in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME"):
        env.pop(k, None)
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONUNBUFFERED"] = "1"
    return env


PROBE = """
import json, vcmrig, vcmrig.settings as s, vcmrig.scenario as sc
from vcmrig.runtime.session import zenoh_config_dir
st = s.load_settings()
print(json.dumps({
    "package": vcmrig.__file__, "config": str(s.DEFAULT_CONFIG_FILE),
    "checkout": None if s.CHECKOUT_ROOT is None else str(s.CHECKOUT_ROOT),
    "zenoh": sorted(p.name for p in zenoh_config_dir(st).glob("*.json5")),
    "scenarios": sorted(p.name for p in sc.SCENARIO_DIR.glob("*.toml")),
    "m": st.plant.m, "kind": st.noise.kind, "kp": st.controller.kp,
}))
"""


def test_wheel_in_a_fresh_venv_outside_the_checkout_runs_lockstep(
    stack: Stack, tmp_path: Path
) -> None:
    venv = _install_wheel(tmp_path)
    away = tmp_path / "elsewhere"
    away.mkdir()
    env = _clean_env(venv)
    py = str(venv / "bin" / "python")

    got = json.loads(_run([py, "-c", PROBE], away, env))
    assert Path(got["package"]).is_relative_to(venv), got
    assert Path(got["config"]).is_relative_to(venv) and got["checkout"] is None, got
    assert set(got["zenoh"]) >= {"peer.json5", "client.json5", "router.json5",
                                 "router-docker.json5"}, got  # fmt: skip
    assert "default.toml" in got["scenarios"], got
    assert (got["m"], got["kind"], got["kp"]) == (0.5, "white", 2577.3)
    # VCMRIG_CONFIG and the environment overrides still layer over the packaged defaults
    user = away / "mine.toml"
    user.write_text('[noise]\nkind = "ar1"\n')
    over = json.loads(
        _run([py, "-c", PROBE], away, {**env, "VCMRIG_CONFIG": str(user), "VCMRIG_PLANT__M": "0.8"})
    )
    assert (over["m"], over["kind"]) == (0.8, "ar1"), over

    # the installed commands: a short lock-step run in peer mode on free loopback ports
    run_env = {**env, "VCMRIG_CONTROLLER__FOLLOWING_ERROR_LIMIT": "0"}
    vcmrig = str(venv / "bin" / "vcmrig")
    net = stack.args()
    ctl = Proc("controller", [vcmrig, "controller", *net], run_env, cwd=away)
    stack.procs.append(ctl)
    ctl.wait_line(r"^READY controller\b")
    record = away / "rig.csv"
    rig = Proc("rig", [vcmrig, "rig", *net, "--lockstep", "--steps", str(STEPS),
                       "--record", str(record)], run_env, cwd=away)  # fmt: skip
    stack.procs.append(rig)
    wait_until(lambda: not rig.alive(), 60, "the installed lock-step run to finish")
    assert rig.popen.returncode == 0, rig.output()
    rows = np.genfromtxt(record, delimiter=",", names=True)
    assert len(rows) == STEPS
    np.testing.assert_array_equal(rows["k"], np.arange(len(rows)) + rows["k"][0])
    assert np.all(rows["flags"].astype(int) & m.FLAG_LOCKSTEP)
    assert ctl.alive(), ctl.output()
