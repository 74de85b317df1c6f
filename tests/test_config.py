import pytest

from skyscout.config import Settings, load_settings, settings_to_yaml
from skyscout.errors import ConfigError


def test_defaults_and_dotted_override():
    s = load_settings(None, ["sim.camera.rate_hz=15", "autopilot.max_speed_m_s=0.8"])
    assert s.sim.camera.rate_hz == 15
    assert s.autopilot.max_speed_m_s == 0.8
    assert Settings().sim.camera.rate_hz == 30


def test_yaml_profile_then_override(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text("sim:\n  rangefinder:\n    noise_std_m: 0.01\nrun:\n  seed: 7\n")
    s = load_settings(p, ["run.seed=9"])
    assert s.sim.rangefinder.noise_std_m == 0.01
    assert s.run.seed == 9


def test_resolved_yaml_roundtrips(tmp_path):
    s = load_settings(None, ["sim.camera.width=320", "sim.camera.height=240"])
    p = tmp_path / "c.yaml"
    p.write_text(settings_to_yaml(s))
    assert load_settings(p) == s


@pytest.mark.parametrize(
    "override, fragment",
    [
        ("sim.camera.ratehz=15", "unknown config key 'sim.camera.ratehz'"),
        ("sim.camera.rate_hz=-1", "sim.camera.rate_hz"),
        ("autopilot.max_speed_m_s=abc", "autopilot.max_speed_m_s"),
        ("nosuch.key=1", "unknown config key 'nosuch'"),
        ("sim.camera.width=500", "sim.camera.width"),
    ],
)
def test_bad_keys_and_values_name_the_key(override, fragment):
    with pytest.raises(ConfigError, match=fragment.replace(".", r"\.")):
        load_settings(None, [override])


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_settings(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("- a\n- b\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_settings(bad)
    with pytest.raises(ConfigError, match="key=value"):
        load_settings(None, ["sim.camera.rate_hz"])
