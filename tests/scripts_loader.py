"""Import a file under scripts/ as a module, so the tests can run its quick mode."""

import importlib.util
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load_script(name_or_path):
    """The module of ``scripts/<name>.py`` (or of a path under scripts/)."""
    path = Path(name_or_path) if str(name_or_path).endswith(".py") else SCRIPTS / f"{name_or_path}.py"
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
