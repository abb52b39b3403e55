"""A package that carries itself: the wheel, installed in a fresh venv outside the checkout, serves the whole
panel, starts the emulator rig and finds the example rig configuration, the protocol vectors and the firmware.

The fresh venv takes the dependencies from the test venv (a ``.pth`` line; installing them again from the
package index cost a minute and a half of every CI run); that the wheel declares every distribution its code
imports is checked apart (``test_the_wheel_declares_what_its_code_imports``).
"""

from __future__ import annotations

import ast
import json
import os
import shutil
import signal
import subprocess
import sys
import sysconfig
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

import httpx
import pytest
from livesupport import TEST_WATCHDOG_MS, free_port, wait_for

ROOT = Path(__file__).resolve().parents[1]
# what a checkout has besides the sources: never copied into the build (a stale build/ could hide a missing file)
_NOT_SOURCES = shutil.ignore_patterns(".git", ".venv", "venv", "build", "dist", "*.egg-info", "__pycache__",
                                      "*.db", "*.db-*", ".pytest_cache", ".ruff_cache")


def _run(cmd: list[str], cwd: Path, timeout: float) -> str:
    p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=_clean_env())
    assert p.returncode == 0, f"{' '.join(cmd)}\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}"
    return p.stdout


def _clean_env() -> dict[str, str]:
    # nothing of the checkout's venv or path may leak into the installed one
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if str(ROOT) not in p)
    return env


def _processes_under(prefix: str) -> list[str]:
    """Command lines of running processes started from ``prefix`` (the fresh venv)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if prefix in cmd:
                out.append(f"{d.name}: {cmd}")
    return out


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv python, site-packages) of the wheel installed in a fresh venv."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=_NOT_SOURCES)
    # the build backend from the test extra (setuptools>=68), not an isolated build env that pip fills from the
    # package index on every run (15-25 s of the CI's critical path)
    _run([sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--no-build-isolation", "-q",
          "-w", str(tmp / "dist")], src, 600)
    wheels = list((tmp / "dist").glob("softpneu-*.whl"))
    assert len(wheels) == 1, wheels
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", str(venv)], tmp, 300)
    py = venv / "bin" / "python"
    site = _run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp, 60).strip()
    # the dependencies: the test venv's site-packages after the fresh one's, and those its .pth files add (a
    # venv whose packages come from another one); as paths, so their .pth files, the checkout's editable
    # install among them, are not run
    deps = [sysconfig.get_paths()["purelib"]] + [p for p in sys.path if p.endswith("site-packages")]
    (Path(site) / "softpneu-test-deps.pth").write_text("".join(f"{p}\n" for p in dict.fromkeys(deps)))
    before = {p.name for p in Path(site).iterdir()}
    _run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheels[0])], tmp, 600)
    added = {p.name for p in Path(site).iterdir()} - before
    _reuse_the_checkouts_kernels(Path(site) / "softpneu")
    _warm_the_kernels(py, tmp)
    return py, Path(site), added


def _reuse_the_checkouts_kernels(package: Path) -> None:
    """Give the installed package the checkout's compiled kernels: numba's cache files (``*.nbi``, ``*.nbc``
    in each ``__pycache__``) copied to the same place in the installed tree.

    A fresh install compiles every kernel on first use: the emulator's, the server's warm-up and the
    session's loop process took about 3 min of every CI run here, for kernels the checkout has already
    compiled from the same sources. numba (0.68 here) keys its cache by a SHA-256 of the source file's contents,
    the function's bytecode, the signature and the CPU, not by the file's path or time, so the copies
    are valid for the installed files, which are byte for byte the checkout's (a numba that keyed them by
    time would ignore them and compile, as before). The kernels the server and
    the emulator use are loaded (or compiled) here first, so that they are in the checkout's cache.
    """
    from softpneu.controllers import Controller
    from softpneu.hardware.emulator import Emulator
    from softpneu.params import preset
    from softpneu.server.api.main import warm_kernels
    from softpneu.simulate import simulate

    warm_kernels()  # what `softpneu serve` compiles as it starts
    Emulator(seed=1)  # the emulator's plant (its constructor calls every kernel once)
    simulate(preset("prototype"), Controller("pid", "planar"), (0.06, 0.0), 0.01)  # the emulator session's law
    for name in ("softpneu", "server", "hardware", "cli"):  # package-dir: server/ is softpneu/server, ...
        dest = package if name == "softpneu" else package / name
        for cache in (ROOT / name).rglob("__pycache__"):
            files = [f for f in cache.iterdir() if f.suffix in (".nbi", ".nbc")]
            if files:
                target = dest / cache.relative_to(ROOT / name)
                target.mkdir(exist_ok=True)
                for f in files:
                    shutil.copy2(f, target / f.name)


@pytest.mark.wheel
@pytest.mark.slow
def test_the_wheel_installs_one_top_level_package(installed):
    *_, added = installed
    assert {a for a in added if not a.endswith(".dist-info")} == {"softpneu"}, added
    assert [a for a in added if a.endswith(".dist-info")] == ["softpneu-0.1.0.dist-info"], added
    *_, site, _ = installed
    assert {"server", "hardware", "web", "cli"} <= {p.name for p in (site / "softpneu").iterdir()}


def _warm_the_kernels(py: Path, cwd: Path) -> None:
    """Start the emulator once, as the server would, and wait for its device line.

    A fresh install has no numba cache: the emulator's first start compiled the plant's kernels (65 s
    measured on this 2-core machine with the suite running), longer than the 30 s the server gave it then
    (``server/rigs.py: EmulatorProcess.start``). With the checkout's kernels in place
    (:func:`_reuse_the_checkouts_kernels`) it loads them instead: this is the installed emulator's first start.
    """
    proc = subprocess.Popen([str(py), "-u", "-m", "softpneu.hardware.emulator", "--pty"], cwd=cwd, env=_clean_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()  # blocks until the kernels are compiled and the device is up
        assert first.startswith("device "), (first, proc.stderr.read() if proc.poll() is not None else "")
    finally:
        proc.terminate()
        proc.communicate(timeout=60)


@pytest.mark.wheel
@pytest.mark.slow
def test_the_installed_package_finds_its_files(installed, tmp_path):
    py, site, _ = installed
    probe = (
        "import json, softpneu\n"
        "from softpneu import hardware, server, web\n"
        "from softpneu.hardware import protocol, rigconfig\n"
        "from softpneu.server.api.web import WEB_DIR\n"
        "cfg = rigconfig.load(rigconfig.EXAMPLE)\n"
        "print(json.dumps(dict(modules=[m.__file__ for m in (hardware, server, softpneu, web)], web=str(WEB_DIR),\n"
        "    example=str(rigconfig.EXAMPLE), preset=cfg.preset, vectors=str(protocol.VECTORS),\n"
        "    n_vectors=sum(1 for ln in protocol.VECTORS.read_text().splitlines() if ln and not ln.startswith('#')),\n"
        "    firmware=sorted(p.name for p in (hardware.FIRMWARE / 'core').iterdir()))))\n")
    found = json.loads(_run([str(py), "-c", probe], tmp_path, 120))
    for path in found["modules"] + [found["web"], found["example"], found["vectors"]]:
        assert Path(path).is_relative_to(site), path  # the installed copy, not the checkout
    assert found["preset"] == "prototype" and found["n_vectors"] > 10
    assert {"device.cpp", "device.h", "protocol.cpp", "cobs.cpp", "crc16.cpp"} <= set(found["firmware"])
    assert (Path(found["web"]) / "vendor" / "uPlot-1.6.32.iife.min.js").is_file()


@pytest.mark.wheel
@pytest.mark.slow
def test_softpneu_serve_from_elsewhere_serves_the_panel_and_runs_the_emulator_rig(installed, tmp_path):
    py, site, _ = installed
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    port = free_port()
    cmd = [str(py.parent / "softpneu"), "serve", "--port", str(port), "--db", str(tmp_path / "experiments.db"),
           "--log-level", "warning", "--rig-config", str(site / "softpneu" / "hardware" / "rig.example.toml")]
    log = (tmp_path / "serve.log").open("w")
    # the tests' emulator watchdog (livesupport.TEST_WATCHDOG_MS): on 250 ms a busy CI run aborted this session
    # ("no answer from the device for 322 ms")
    env = dict(_clean_env(), SOFTPNEU_EMULATOR_WATCHDOG_MS=str(TEST_WATCHDOG_MS))
    proc = subprocess.Popen(cmd, cwd=elsewhere, env=env, stdout=log, stderr=subprocess.STDOUT)
    venv = str(py.parent.parent)
    http = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30)
    try:

        def up() -> bool:
            assert proc.poll() is None, (tmp_path / "serve.log").read_text()
            try:
                return http.get("/api").status_code == 200
            except httpx.TransportError:
                return False

        assert wait_for(up, 120.0, 0.2), "softpneu serve did not answer"
        page = http.get("/")
        assert page.status_code == 200 and "softpneu control panel" in page.text
        for path in ("/web/api.js", "/web/plans.js", "/web/app.js", "/web/sweeps.js", "/web/experiments.js",
                     "/web/style.css",
                     "/web/vendor/uPlot-1.6.32.iife.min.js", "/web/vendor/uPlot-1.6.32.min.css"):
            r = http.get(path)
            assert r.status_code == 200 and len(r.content) > 200, path
            assert f'"{path}"' in page.text or path not in ("/web/api.js", "/web/plans.js", "/web/app.js",
                                                                   "/web/sweeps.js", "/web/experiments.js")
        viser = http.get("/viser/")  # the 3D view (viser's own client, through the proxy)
        assert viser.status_code == 200 and "<html" in viser.text.lower()
        assert http.get("/api/meta").json()["statuses"][0] == "running"
        r = http.post("/api/sessions", json={"rig": "emulator", "preset": "prototype", "controller": "pid",
                                              "gains": {"Kp": 20.0, "Kd": 2.0, "Ki": 10.0},
                                              "setpoint": {"theta": 0.06}, "duration": 1.0, "wait": True},
                      timeout=180)
        assert r.status_code == 201, r.text
        run = r.json()
        assert run["status"] == "completed", run.get("error")
        info = http.get(f"/api/runs/{run['id']}").json()["rig_info"]
        assert info["config"] == "emulator" and info["port"].startswith("/dev/pts/")
        # the environment's setting reached the server's emulator
        assert http.get("/api/rigs/emulator/state").json()["watchdog_ms"] == TEST_WATCHDOG_MS
        assert any("softpneu.hardware.emulator" in c for c in _processes_under(venv))  # the server's emulator child
    finally:
        http.close()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(30)
        log.close()
    assert wait_for(lambda: not _processes_under(venv), 30.0, 0.2), _processes_under(venv)


def _imported_top_modules(package_dirs: list[Path]) -> dict[str, str]:
    """Top-level modules imported at any level of the packages' code -> a file importing it."""
    found: dict[str, str] = {}
    for d in package_dirs:
        for f in d.rglob("*.py"):
            for node in ast.walk(ast.parse(f.read_text(), str(f))):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    found.setdefault(name.split(".")[0], str(f.relative_to(ROOT)))
    return found


def test_the_wheel_declares_what_its_code_imports():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = {n for r in project["dependencies"] for n in _dist_names(r)}
    optional = {n for extra in project.get("optional-dependencies", {}).values() for r in extra
                for n in _dist_names(r)}
    own = {"softpneu", "server", "hardware", "cli", "web"}  # the folders package-dir maps into softpneu
    dists = packages_distributions()
    missing = {}
    for mod, where in _imported_top_modules([ROOT / p for p in sorted(own)]).items():
        if mod == "softpneu" or mod in sys.stdlib_module_names or mod == "__future__":
            continue
        names = {_dist_name(d) for d in dists.get(mod, [_NOT_INSTALLED.get(mod, mod)])}
        if not names & (declared | optional):
            missing[mod] = where
    assert not missing, f"imported but not declared in pyproject.toml: {missing}"
    assert {"numpy", "scipy", "numba", "fastapi", "uvicorn", "viser", "pyserial", "sqlite-utils"} <= declared


# optional distributions the test venv does not have, by the module they provide
_NOT_INSTALLED = {"sksurgerynditracker": "scikit-surgerynditracker"}


def _dist_names(requirement: str) -> set[str]:
    """The distribution a requirement names, and those its extras name (``dask[distributed]``)."""
    head = requirement.split(";")[0]
    extras = head.split("[", 1)[1].split("]")[0].split(",") if "[" in head else []
    return {_dist_name(head)} | {e.strip().lower() for e in extras if e.strip()}


def _dist_name(requirement: str) -> str:
    name = requirement.split(";")[0].split("[")[0]
    for sep in "<>=!~ ":
        name = name.split(sep)[0]
    return name.strip().lower().replace("_", "-")
