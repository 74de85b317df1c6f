import builtins
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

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


SkyscoutCli = Callable[..., subprocess.CompletedProcess]


@pytest.fixture(scope="session")
def skyscout_cli() -> SkyscoutCli:
    """``skyscout_cli(*args, cwd=..., timeout=600)``: ``python -m skyscout ARGS`` in a subprocess (the
    installed command as a user runs it), output captured as text."""

    def run(*args: str, cwd: Path | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        return subprocess.run([sys.executable, "-m", "skyscout", *args], cwd=cwd, env=env, capture_output=True,
                              text=True, timeout=timeout)

    return run
