#!/usr/bin/env python3
"""Quick start without installing anything by hand: makes .venv, installs the project, runs it.

    python3 run.py paper      # build the FMUs, validate them, reproduce the paper -> results/paper/
    python3 run.py test       # the test suite (what CI runs)
    python3 run.py shell CMD  # any command inside the project's virtual environment

Needs only Python >= 3.10 (with venv) and a C compiler; packages come from PyPI.
"""
import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
STAMP = VENV / ".worm-cosim-installed"
COMMANDS = ("paper", "test", "shell")


def _say(msg):
    print(f"[run.py] {msg}", flush=True)


def ensure_venv():
    if sys.version_info < (3, 10):
        sys.exit(f"[run.py] Python >= 3.10 is needed, this is {sys.version.split()[0]}")
    if not (BIN / "python").exists():
        _say(f"creating {VENV}")
        try:
            venv.EnvBuilder(with_pip=True).create(VENV)
        except Exception as exc:  # Debian/Ubuntu without python3-venv
            sys.exit(f"[run.py] could not create a virtual environment ({exc}); on Debian/Ubuntu: "
                     f"apt install python3-venv")
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if not STAMP.exists() or STAMP.read_text() != want:
        _say("installing the project and its dependencies into .venv (first run only)")
        pip = [str(BIN / "python"), "-m", "pip", "install", "--disable-pip-version-check", "-q"]
        subprocess.check_call(pip + ["--upgrade", "pip"])
        subprocess.check_call(pip + ["-e", f"{ROOT}[test]"])
        STAMP.write_text(want)
    compile_sources()


def compile_sources():
    """Bytecode of the project's own modules (``__pycache__``), as a regular pip install writes it.

    An editable install leaves it to Python, which writes it at the first import unless
    PYTHONDONTWRITEBYTECODE is set; then every command would compile the modules from source again
    (~60-80 ms of each ``worm-cosim`` start).  Up-to-date files are skipped, so this costs little."""
    dirs = [str(ROOT / d) for d in ("orchestrator", "fmus") if (ROOT / d).is_dir()]
    subprocess.call([str(BIN / "python"), "-m", "compileall", "-q"] + dirs,
                    stdout=subprocess.DEVNULL)


def main(argv):
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    what, rest = argv[0], argv[1:]
    if what not in COMMANDS:  # before any .venv is made
        import difflib

        close = difflib.get_close_matches(what, COMMANDS, n=1, cutoff=0.5)
        print(f"[run.py] unknown command {what!r}" + (f" (did you mean {close[0]!r}?)" if close else "")
              + f"; the commands are {', '.join(COMMANDS)} (python3 run.py --help)", file=sys.stderr)
        return 2
    ensure_venv()
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    if what == "paper":
        cmd = [str(BIN / "worm-cosim"), "paper", "--out", "results/paper"] + rest
    elif what == "test":
        cmd = [str(BIN / "python"), "-m", "pytest"] + (rest or ["-q"])
    else:  # shell
        cmd = rest or [str(BIN / "python")]
    _say(" ".join(cmd))
    return subprocess.call(cmd, cwd=ROOT, env=env)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
