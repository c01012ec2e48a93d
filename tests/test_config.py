"""Configuration: defaults, TOML overrides, errors naming the key, printed TOML round trip."""

from __future__ import annotations

import tomllib

import pytest

from pipeline.cli import main
from pipeline.config import Config
from pipeline.errors import ConfigError


def test_defaults_and_override(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[run]\nstrict = true\n")
    cfg = Config.load(f)
    assert cfg.run.strict is True and cfg.source == str(f)
    assert Config.load().run.strict is False


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[nosuch]\nx = 1\n", "nosuch"),
        ("[run]\nbogus = 1\n", "run.bogus"),
        ("[run]\nstrict = 'yes'\n", "run.strict"),
        # out of range: a NaN threshold would silently disable what it guards
        ("[frames]\nfallback_below_deg = nan\n", "frames.fallback_below_deg"),
        ("[frames]\nfallback_below_deg = 90.5\n", "frames.fallback_below_deg"),
        ("[angles]\nplane_undefined_below_deg = -1.0\n", "angles.plane_undefined_below_deg"),
        ("[landmarks]\nmax_cluster_rms_m = nan\n", "landmarks.max_cluster_rms_m"),
        ("[landmarks]\nmin_cluster_markers = 2\n", "landmarks.min_cluster_markers"),
        ("[landmarks]\ncalibration_max_frames = 5\n", "landmarks.calibration_max_frames"),
        ("[landmarks]\nlowpass_hz = 0.0\n", "landmarks.lowpass_hz"),
    ],
)
def test_errors_name_the_key_and_file(tmp_path, text, key):
    f = tmp_path / "c.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        Config.load(f)
    assert err.value.key == key and str(f) in str(err.value)


def test_invalid_toml_is_a_config_error(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[run\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        Config.load(f)


def test_printed_config_reads_back_identically(tmp_path, capsys):
    assert main(["config"]) == 0
    text = capsys.readouterr().out
    f = tmp_path / "eff.toml"
    f.write_text(text)
    assert tomllib.loads(text)  # valid TOML
    assert Config.load(f).sections == Config.load().sections
