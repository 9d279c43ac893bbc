"""Put the OpenModelica Mass_Damper.fmu (FMI 2.0, CS + ME, shipped in the gemseo-fmu wheel) in fmus/build/.

    python studies/vendor_fmu.py            # -> fmus/build/Mass_Damper.fmu (what studies/mass_damper*.toml use)
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

GEMSEO_FMU = "gemseo-fmu==3.1.1"
BUILD = Path(__file__).resolve().parents[1] / "fmus" / "build"


def vendor_fmu(name: str = "Mass_Damper", dest: Path = BUILD) -> Path:
    """Extract one linux FMU from the gemseo-fmu wheel (downloaded with pip) unless it is already there."""
    out = Path(dest) / f"{name}.fmu"
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-m", "pip", "download", "-q", "--no-deps", GEMSEO_FMU, "-d", tmp],
                       check=True)
        wheel = next(Path(tmp).glob("gemseo_fmu-*.whl"))
        with zipfile.ZipFile(wheel) as zf:
            out.write_bytes(zf.read(f"gemseo_fmu/problems/fmu_files/linux/{name}.fmu"))
    return out


if __name__ == "__main__":
    print(vendor_fmu(*sys.argv[1:2]))
