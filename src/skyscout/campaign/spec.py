"""The campaign spec: which experiments to run, how many times, with which seeds and config overrides.

A spec is a YAML file (or the built-in ``dissertation`` preset)::

    name: speed-sweep              # optional; names the default output folder
    overrides: {sim.camera.rate_hz: 15}   # optional; applied to every experiment
    experiments:
      - kind: height-test          # height-test | explore
        test: 3                    # height-test: 1-5 (Table 2)
        runs: 2                    # seeds seed .. seed+runs-1 ...
        seed: 1
      - kind: explore
        scene: room                # explore: a built-in scene or a scene YAML (relative to the spec file)
        estimator: full            # full | groundtruth
        use_height: false          # without the height block (Table 5)
        autopilot: sim             # sim | ardupilot (SITL on the simulator's physics, $SKYSCOUT_SITL_BINARY)
        seeds: [3, 5, 8]           # ... or an explicit list
        max_time_s: 600
        overrides: {mission.speed_m_s: 0.8}

Every mistake raises ``ConfigError`` naming the field, e.g. ``experiments[0].runs``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from skyscout.config import load_settings
from skyscout.errors import ConfigError, SceneError
from skyscout.experiments.height_tests import HEIGHT_TESTS
from skyscout.sim.scene import load_scene

Kind = Literal["height-test", "explore"]
PRESETS = ("dissertation",)


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Experiment(_Frozen):
    """One experiment: a kind, what it flies, its seeds and its config overrides."""

    kind: Kind
    name: str | None = Field(None, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$", max_length=80)
    test: int | None = Field(None, ge=1, le=5)  # height-test
    scene: str | None = None  # explore
    runs: int | None = Field(None, ge=1, le=10_000)
    seed: int = Field(0, ge=0)  # the first seed: runs use seed .. seed+runs-1
    seeds: tuple[int, ...] | None = None  # or an explicit list (then runs is len(seeds) or absent)
    estimator: Literal["full", "groundtruth"] = "full"  # explore
    use_height: bool = True  # explore: False removes the height block (Table 5)
    # explore: the flight controller; "ardupilot" is SITL on the simulator's physics ($SKYSCOUT_SITL_BINARY)
    autopilot: Literal["sim", "ardupilot"] = "sim"
    max_time_s: float = Field(600.0, gt=0.0)  # explore: simulated seconds
    mode: Literal["default", "paper"] = "default"  # height-test: ours or the dissertation's method
    baseline: Literal["hough", "ransac"] = "hough"  # height-test: the plane estimator
    overrides: dict[str, Any] = Field(default_factory=dict)  # dotted config keys -> values
    timeout_s: float | None = Field(None, gt=0.0)  # wall-clock limit per run; None: no limit
    mission_report: bool = True  # explore: the per-run report.html of `skyscout explore`

    @property
    def seed_list(self) -> tuple[int, ...]:
        """The seeds of this experiment's runs, in order."""
        if self.seeds is not None:
            return self.seeds
        return tuple(range(self.seed, self.seed + (self.runs or 1)))

    @property
    def ident(self) -> str:
        """A stable id from the content (not the position in the spec), so a reordered spec still resumes."""
        if self.name:
            return self.name
        if self.kind == "height-test":
            base = f"height-test{self.test}"
            base += "" if self.mode == "default" else f"-{self.mode}"
            base += "" if self.baseline == "hough" else f"-{self.baseline}"
        else:
            stem = Path(str(self.scene)).stem if str(self.scene).endswith((".yaml", ".yml")) else str(self.scene)
            base = f"explore-{stem}-{self.estimator}" + ("" if self.use_height else "-noheight")
            base += "" if self.autopilot == "sim" else f"-{self.autopilot}"
            base += "" if self.max_time_s == 600.0 else f"-{self.max_time_s:g}s"
        if self.overrides:
            blob = json.dumps(self.overrides, sort_keys=True, default=str)
            base += "-" + hashlib.sha1(blob.encode()).hexdigest()[:6]
        return base


class CampaignSpec(_Frozen):
    """A whole campaign: experiments and overrides shared by all of them."""

    name: str = Field("campaign", pattern=r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$", max_length=80)
    overrides: dict[str, Any] = Field(default_factory=dict)
    experiments: tuple[Experiment, ...] = Field(..., min_length=1)


def _loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "spec"


def _format(err: ValidationError) -> str:
    first = err.errors()[0]
    where = _loc(tuple(first["loc"]))
    if first["type"] == "extra_forbidden":
        return f"campaign spec: unknown field '{where}'"
    if first["type"] == "missing":
        return f"campaign spec: '{where}' is required"
    return f"campaign spec: '{where}': {first['msg']}"


def _override_list(tree: dict[str, Any]) -> list[str]:
    return [f"{k}={json.dumps(v) if not isinstance(v, str) else v}" for k, v in tree.items()]


def experiment_overrides(spec: CampaignSpec, exp: Experiment) -> list[str]:
    """The dotted ``key=value`` overrides of one experiment: the campaign's, then the experiment's."""
    return _override_list(spec.overrides) + _override_list(exp.overrides)


def _check(spec: CampaignSpec, base: Path | None) -> CampaignSpec:
    """Kind-specific rules, seeds, unique ids and valid overrides; scene files resolved against ``base``."""
    fixed: list[Experiment] = []
    seen: dict[str, int] = {}
    try:
        load_settings(None, _override_list(spec.overrides))
    except ConfigError as exc:
        raise ConfigError(f"campaign spec: 'overrides': {exc}") from None
    for i, exp in enumerate(spec.experiments):
        where = f"experiments[{i}]"
        if exp.kind == "height-test":
            if exp.test is None:
                raise ConfigError(f"campaign spec: '{where}.test' is required for kind height-test (1-5)")
            if exp.test not in HEIGHT_TESTS:
                raise ConfigError(f"campaign spec: '{where}.test': unknown height test {exp.test}")
            if exp.scene is not None:
                raise ConfigError(f"campaign spec: '{where}.scene': a height-test flies its own course; use test")
        else:
            if not exp.scene:
                raise ConfigError(f"campaign spec: '{where}.scene' is required for kind explore")
            if exp.test is not None:
                raise ConfigError(f"campaign spec: '{where}.test': only for kind height-test")
            if base is not None and exp.scene.endswith((".yaml", ".yml")) and not Path(exp.scene).is_absolute():
                exp = exp.model_copy(update={"scene": str((base / exp.scene).resolve())})
            try:  # a scene that does not load fails here, before anything runs
                load_scene(str(exp.scene))
            except SceneError as exc:
                raise ConfigError(f"campaign spec: '{where}.scene': {exc}") from None
        if exp.seeds is not None:
            if not exp.seeds:
                raise ConfigError(f"campaign spec: '{where}.seeds' must not be empty")
            if exp.runs is not None and exp.runs != len(exp.seeds):
                raise ConfigError(f"campaign spec: '{where}.runs' is {exp.runs} but seeds lists {len(exp.seeds)}")
            if any(s < 0 for s in exp.seeds):
                raise ConfigError(f"campaign spec: '{where}.seeds': seeds must be >= 0")
            if len(set(exp.seeds)) != len(exp.seeds):
                raise ConfigError(f"campaign spec: '{where}.seeds': a seed is listed twice")
        elif exp.runs is None:
            raise ConfigError(f"campaign spec: '{where}.runs' is required (or give seeds)")
        try:
            load_settings(None, experiment_overrides(spec, exp))
        except ConfigError as exc:
            raise ConfigError(f"campaign spec: '{where}.overrides': {exc}") from None
        if exp.ident in seen:
            raise ConfigError(f"campaign spec: '{where}' has the same id '{exp.ident}' as "
                              f"experiments[{seen[exp.ident]}]: give one of them a name")
        seen[exp.ident] = i
        fixed.append(exp)
    return spec.model_copy(update={"experiments": tuple(fixed)})


def parse_spec(tree: Any, base: Path | None = None) -> CampaignSpec:
    """A spec from its YAML tree; ``ConfigError`` naming the bad field otherwise."""
    if not isinstance(tree, dict):
        raise ConfigError("campaign spec: the top level must be a mapping with an 'experiments' list")
    try:
        spec = CampaignSpec.model_validate(tree)
    except ValidationError as exc:
        raise ConfigError(_format(exc)) from None
    return _check(spec, base)


def load_spec(path: Path) -> CampaignSpec:
    """Read and validate a spec YAML file; scene files in it are relative to the file's folder."""
    path = Path(path)
    try:
        tree = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"campaign spec not found: {path}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"campaign spec {path} is not valid YAML: {exc}") from None
    tree = tree if not isinstance(tree, dict) or "name" in tree else {**tree, "name": _safe_name(path.stem)}
    return parse_spec(tree, base=path.parent)


def with_overrides(spec: CampaignSpec, items: list[str]) -> CampaignSpec:
    """``spec`` with ``key=value`` overrides added to the campaign's (they win over the spec file's)."""
    extra: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"override '{item}' must look like key=value")
        key, value = item.split("=", 1)
        extra[key.strip()] = yaml.safe_load(value) if value.strip() else value
    return _check(spec.model_copy(update={"overrides": {**spec.overrides, **extra}}), None)


def _safe_name(stem: str) -> str:
    out = "".join(c if c.isalnum() or c in "_.+-" else "-" for c in stem).lstrip("-_.+")
    return out or "campaign"


def dissertation_preset() -> CampaignSpec:
    """§5.2: height tests 1-5 x 30 runs; room x 30; lshape x 30; lshape without the height block x 30."""
    seeds = {"seed": 0, "runs": 30}
    return parse_spec({
        "name": "dissertation",
        "experiments": [
            *({"kind": "height-test", "test": t, **seeds} for t in sorted(HEIGHT_TESTS)),
            {"kind": "explore", "scene": "room", "estimator": "full", "max_time_s": 600.0, **seeds},
            {"kind": "explore", "scene": "lshape", "estimator": "full", "max_time_s": 1200.0, **seeds},
            {"kind": "explore", "scene": "lshape", "estimator": "full", "use_height": False, "max_time_s": 1200.0,
             **seeds},
        ],
    })


def preset(name: str) -> CampaignSpec:
    """A built-in spec by name (``dissertation``)."""
    if name != "dissertation":
        raise ConfigError(f"unknown campaign preset '{name}' (presets: {', '.join(PRESETS)})")
    return dissertation_preset()


def spec_to_yaml(spec: CampaignSpec) -> str:
    """The resolved spec as YAML (round-trips through ``parse_spec``)."""
    return yaml.safe_dump(spec.model_dump(mode="json", exclude_defaults=True), sort_keys=False)
