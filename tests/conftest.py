import builtins
import os
from collections.abc import Callable

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


@pytest.fixture
def fail_import(monkeypatch: pytest.MonkeyPatch) -> Callable[[str, str], None]:
    """``fail_import(package, message)``: importing ``package`` (or a submodule) raises ImportError(message)
    for the rest of the test; every other import goes through."""

    def install(package: str, message: str) -> None:
        real_import = builtins.__import__

        def failing(name: str, *args: object, **kwargs: object) -> object:
            if name == package or name.startswith(package + "."):
                raise ImportError(message)
            return real_import(name, *args, **kwargs)

        monkeypatch.setattr(builtins, "__import__", failing)

    return install
