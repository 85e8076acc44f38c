"""Load a reproduce/ script as a module, its siblings importable as when it is run from a shell."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

REPRODUCE = Path(__file__).resolve().parents[1] / "reproduce"


def load_script(name: str) -> ModuleType:
    """reproduce/<name>.py, executed afresh as module `reproduce_<name>`. reproduce/ is on
    sys.path only while it runs: the siblings it imports (`study`, `_sweep`, ...) stay cached."""
    spec = importlib.util.spec_from_file_location(f"reproduce_{name}", REPRODUCE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # a dataclass resolves its module through sys.modules
    sys.path.insert(0, str(REPRODUCE))
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[spec.name]  # as a failed import leaves no module behind
        raise
    finally:
        sys.path.remove(str(REPRODUCE))
    return module
