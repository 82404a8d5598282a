#!/usr/bin/env python3
"""Set up (or check) the project's Python 3.11 venv with ROS 2 Jazzy from PyPI.

Idempotent: every step keeps a stamp (a hash of its inputs) in ``.venv/.ffcell/``
and is skipped when the stamp matches, so on a set-up tree this only checks.

Steps:
  1. tools: Python 3.11, cmake, a C and a C++ compiler;
  2. ``.venv`` created if missing;
  3. pinned packages from ``requirements.txt`` under ``constraints.txt``;
  4. the wheel builder's Python paths in the venv's CMake files rewritten
     (see ../shared/ROS2_FROM_PYPI.md);
  5. ``ff_interfaces`` and the PyPI-only interface packages (``pypi_only/``: tf2_msgs)
     built with rosidl and installed into the venv when their files change;
  6. the project's ament_python packages installed in editable mode;
  7. an import check of rclpy, the generated interfaces and Pinocchio.

Runs with the standard library only, under any Python 3.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV = ROOT / ".venv"
STAMPS = VENV / ".ffcell"
BUILD = ROOT / "build"
#: rosidl packages built into the venv, in build order: the project's own, then those a stock
#: ROS 2 install has but PyPI lacks (COLCON_IGNORE keeps them out of a cell PC's colcon build).
INTERFACE_PACKAGES = (ROOT / "ff_interfaces", ROOT / "pypi_only" / "tf2_msgs")
PY_PACKAGES = ("kawasaki_bridge", "netft_node", "ff_control", "sim_cell", "ff_tools",
               "ff_params", "ff_shutdown", "ff_cdr")
WHEEL_BUILDER_INCLUDE = "/opt/python/cp311-cp311/include/python3.11"
WHEEL_BUILDER_NUMPY = "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"


class SetupError(RuntimeError):
    """A set-up step failed; the message names the missing piece."""


def say(message: str) -> None:
    """Print one progress line."""
    print(f"[setup] {message}", flush=True)


def run(cmd: list[str], what: str, env: dict[str, str] | None = None,
        cwd: Path | None = None) -> str:
    """Run a command, raising SetupError with its output tail on failure."""
    proc = subprocess.run(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True)
    if proc.returncode != 0:
        tail = "\n".join(proc.stdout.splitlines()[-30:])
        raise SetupError(f"{what} failed (exit {proc.returncode}): {' '.join(cmd)}\n{tail}")
    return proc.stdout


def digest(paths: list[Path], extra: str = "") -> str:
    """Hash file contents (and names) of the given files and folders."""
    h = hashlib.sha256(extra.encode())
    for top in paths:
        files = sorted(p for p in top.rglob("*") if p.is_file()) if top.is_dir() else [top]
        for f in files:
            if "__pycache__" in f.parts or f.suffix == ".pyc" or ".egg-info" in str(f):
                continue
            h.update(str(f.relative_to(ROOT)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def stamp_ok(name: str, value: str) -> bool:
    f = STAMPS / name
    return f.is_file() and f.read_text() == value


def write_stamp(name: str, value: str) -> None:
    STAMPS.mkdir(parents=True, exist_ok=True)
    (STAMPS / name).write_text(value)


def venv_python() -> Path:
    return VENV / "bin" / "python"


def check_tools() -> None:
    missing = [t for t in ("cmake",) if shutil.which(t) is None]
    if not (shutil.which("cc") or shutil.which("gcc")):
        missing.append("a C compiler (cc/gcc)")
    if not (shutil.which("c++") or shutil.which("g++")):
        missing.append("a C++ compiler (c++/g++)")
    if missing:
        raise SetupError("missing on this machine: " + ", ".join(missing)
                         + " (needed to build ff_interfaces)")


def find_python311() -> str:
    candidates = [sys.executable, "python3.11", "python3", "python"]
    for c in candidates:
        exe = shutil.which(c) if not os.path.isabs(c) else c
        if not exe:
            continue
        out = subprocess.run([exe, "-c", "import sys;print(sys.version_info[:2])"],
                             capture_output=True, text=True)
        if out.returncode == 0 and out.stdout.strip() == "(3, 11)":
            return exe
    raise SetupError("Python 3.11 not found (the ROS 2 Jazzy wheels are built for CPython 3.11)")


def ensure_venv() -> None:
    if venv_python().exists():
        return
    exe = find_python311()
    say(f"creating .venv with {exe}")
    run([exe, "-m", "venv", str(VENV)], "creating the venv")


def ensure_packages() -> None:
    req, con = ROOT / "requirements.txt", ROOT / "constraints.txt"
    key = digest([req, con])
    if stamp_ok("packages", key):
        return
    say("installing pinned packages from PyPI (requirements.txt, constraints.txt)")
    t0 = time.monotonic()
    try:
        run([str(venv_python()), "-m", "pip", "install", "--quiet", "-r", str(req),
             "-c", str(con)], "pip install")
    except SetupError as err:
        text = str(err)
        if any(s in text for s in ("Failed to establish", "Temporary failure in name",
                                   "Network is unreachable", "No matching distribution")):
            raise SetupError("cannot download the pinned packages: no network access to "
                             "PyPI (or a pin is not served there)\n" + text) from err
        raise
    say(f"packages installed in {time.monotonic() - t0:.0f} s")
    write_stamp("packages", key)


def venv_paths() -> tuple[str, str]:
    out = run([str(venv_python()), "-c",
               "import sysconfig, numpy; print(sysconfig.get_paths()['include']);"
               " print(numpy.get_include())"], "reading the venv's include paths",
              env=bare_env())
    include, numpy_include = out.strip().splitlines()[-2:]
    return include, numpy_include


def bare_env() -> dict[str, str]:
    env = dict(os.environ)
    env["VIRTUAL_ENV"] = str(VENV)
    env["PATH"] = f"{VENV / 'bin'}:{env.get('PATH', '')}"
    env.pop("PYTHONHOME", None)
    return env


def fix_cmake_paths() -> None:
    share = VENV / "share"
    files = [p for p in share.glob("*/cmake/*.cmake")]
    stale = [p for p in files if WHEEL_BUILDER_INCLUDE in p.read_text(errors="replace")
             or WHEEL_BUILDER_NUMPY in p.read_text(errors="replace")]
    if not stale:
        return
    include, numpy_include = venv_paths()
    say(f"rewriting wheel-builder Python paths in {len(stale)} CMake files")
    for p in stale:
        text = p.read_text()
        text = text.replace(WHEEL_BUILDER_NUMPY, numpy_include)
        text = text.replace(WHEEL_BUILDER_INCLUDE, include)
        p.write_text(text)


def build_interfaces() -> None:
    for src in INTERFACE_PACKAGES:
        build_interface(src)


def build_interface(src: Path) -> None:
    name = src.name
    key = digest([src])
    if stamp_ok(name, key):
        return
    say(f"building {name} (rosidl) into the venv")
    t0 = time.monotonic()
    env = bare_env()
    env["AMENT_PREFIX_PATH"] = str(VENV)
    env["CMAKE_PREFIX_PATH"] = str(VENV)
    build = BUILD / name
    if build.exists():
        shutil.rmtree(build)
    py = str(venv_python())
    run(["cmake", "-S", str(src), "-B", str(build), f"-DCMAKE_PREFIX_PATH={VENV}",
         f"-DCMAKE_INSTALL_PREFIX={VENV}", f"-DPython3_EXECUTABLE={py}",
         "-DBUILD_TESTING=OFF"], f"configuring {name}", env=env)
    run(["cmake", "--build", str(build), "-j2"], f"building {name}", env=env)
    run(["cmake", "--install", str(build)], f"installing {name}", env=env)
    say(f"{name} built in {time.monotonic() - t0:.0f} s")
    write_stamp(name, key)


def install_python_packages() -> None:
    dirs = [ROOT / p for p in PY_PACKAGES]
    key = digest([d / f for d in dirs for f in ("setup.py", "setup.cfg", "package.xml")
                  if (d / f).exists()], extra=str(ROOT))
    if stamp_ok("editable", key):
        return
    say("installing " + ", ".join(PY_PACKAGES) + " in editable mode")
    cmd = [str(venv_python()), "-m", "pip", "install", "--quiet", "--no-deps",
           "--no-build-isolation", "--config-settings", "editable_mode=compat"]
    for d in dirs:
        cmd += ["-e", str(d)]
    run(cmd, "editable install of the project's packages", env=bare_env())
    write_stamp("editable", key)


def import_check() -> None:
    code = ("import rclpy, pinocchio, filterpy, mcap;"
            "from ff_interfaces.action import ForceFeedback, Move;"
            "from ff_interfaces.msg import ControllerStatus, JointMoments;"
            "from tf2_msgs.msg import TFMessage;"
            "import kawasaki_bridge, netft_node, ff_control, sim_cell, ff_tools, ff_params,"
            " ff_shutdown, ff_cdr")
    run([str(venv_python()), "-c", code], "import check (rclpy, ff_interfaces, pinocchio, "
        "project packages)", env=bare_env())


def main() -> int:
    t0 = time.monotonic()
    try:
        check_tools()
        ensure_venv()
        ensure_packages()
        fix_cmake_paths()
        build_interfaces()
        install_python_packages()
        import_check()
    except SetupError as err:
        print(f"[setup] ERROR: {err}", file=sys.stderr, flush=True)
        return 1
    say(f"environment ready in {time.monotonic() - t0:.1f} s ({VENV})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
