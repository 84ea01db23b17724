"""The wheel carries what the package reads at run time: the models (mapped from the
checkout's models/), the scenarios, the demo session, the EDS, the LCM and console files.
(.ci/wheel_check installs it in a clean environment and runs it from an empty folder.)"""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_wheel_ships_the_models_and_the_package_data(tmp_path):
    # Built from a copy: setuptools builds in the source tree, and its build/ would linger.
    source = tmp_path / "src"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(".git", ".venv", "build", "out", "*.egg-info",
                                                                "__pycache__", "dist"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path / "dist"),
                    str(source)], check=True, capture_output=True)
    wheel, = (tmp_path / "dist").glob("uadt_drake-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    models = [p for p in (ROOT / "models").rglob("*") if p.is_file()]
    assert models
    for path in models:
        assert f"uadt_drake/models/{path.relative_to(ROOT / 'models').as_posix()}" in names, path
    package = ROOT / "uadt_drake"
    data = [p for pattern in ("*.yaml", "sessions/*.csv", "drivers/*.eds", "lcmtypes/*.lcm", "console/static/*")
            for p in package.glob(pattern)]
    for path in data:
        assert f"uadt_drake/{path.relative_to(package).as_posix()}" in names, path
    assert not any(name.startswith("models/") for name in names)  # nothing beside the package


def test_models_dir_is_the_checkouts_or_the_packages():
    from uadt_drake.config import MODELS_DIR, PACKAGE_DIR

    assert (MODELS_DIR / "package.xml").is_file()
    assert MODELS_DIR in (PACKAGE_DIR / "models", PACKAGE_DIR.parent / "models")
