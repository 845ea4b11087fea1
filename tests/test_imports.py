"""control_core stays pure: importing all of it pulls in no web, 3-D or fieldbus library."""

import subprocess
import sys

FORBIDDEN = ("fastapi", "uvicorn", "viser", "pymodbus", "pyigtl", "websockets")


def test_control_core_imports_no_io_libraries():
    code = (
        "import importlib, pkgutil, sys, control_core\n"
        "for m in pkgutil.walk_packages(control_core.__path__, 'control_core.'):\n"
        "    importlib.import_module(m.name)\n"
        f"bad = [n for n in {FORBIDDEN!r} if n in sys.modules]\n"
        "print(len(list(pkgutil.walk_packages(control_core.__path__))))\n"
        "assert not bad, bad\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert int(proc.stdout.strip()) >= 10  # the walk really imported the package's modules
