"""The kernel before issue 14 (commit 873eb56), or another commit's, importable side by side as ``softpneu_old``.

For ``bench/bench_sim.py`` only: ``git archive`` of that commit's ``softpneu/`` into a folder
outside the repository (``$TMPDIR/softpneu-old-873eb56``; numba's cache of it stays there), the
package renamed (its imports are relative; the absolute ones of the generated kernels are rewritten),
prepended to ``sys.path``. ``bench_kernel.py --old COMMIT`` picks the commit (``SOFTPNEU_OLD_COMMIT``).
"""

from __future__ import annotations

import io
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path
from types import ModuleType

OLD_COMMIT = "873eb56"
ROOT = Path(__file__).resolve().parent.parent


def load(commit: str = OLD_COMMIT) -> ModuleType:
    """Import the package as it was at ``commit``; returns the ``softpneu_old`` module."""
    dest = Path(tempfile.gettempdir()) / f"softpneu-old-{commit}"
    pkg = dest / "softpneu_old"
    if not (pkg / "__init__.py").exists():
        blob = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "softpneu"], check=True,
                              capture_output=True).stdout
        tmp = dest.with_name(dest.name + ".part")
        with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
            tar.extractall(tmp, filter="data")
        for f in (tmp / "softpneu").rglob("*.py"):  # absolute imports (the generated kernels) into the copy too
            text = f.read_text()
            new = text.replace("from softpneu.", "from softpneu_old.")
            new = new.replace("import softpneu.", "import softpneu_old.")
            if new != text:
                f.write_text(new)
        dest.mkdir(parents=True, exist_ok=True)
        (tmp / "softpneu").rename(pkg)
        tmp.rmdir()
    if str(dest) not in sys.path:
        sys.path.insert(0, str(dest))
    import softpneu_old

    return softpneu_old
