"""Settings: defaults (thesis IRIS+, §11.1 gains, 35 Hz, 100 ms), TOML < environment < CLI, validation."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import pytest
from pydantic import ValidationError

from groundstation.commands.serve import mocap_override
from groundstation.settings import (
    add_settings_arguments,
    load_settings,
    overrides_to_dict,
    parse_override,
    settings_from_args,
)


def test_defaults_are_the_thesis() -> None:
    s = load_settings()
    assert s.vehicle.m_vehicle_kg == 1.442 and s.vehicle.arm is None
    g = s.gains.flight_gains()
    assert (g.kb, g.ks, g.kn, g.ky, g.k_i, g.k_tilde, g.c_tilde) == (0.5, 0.15, 4.0, 5.0, (1.5, 1.5, 2.0), 0.5, 1.0)
    assert s.loop.rate_hz == 35.0 and s.safety.mocap_timeout_s == 0.1
    assert s.link.source_system == 255 and s.link.source_component == 190
    m = s.vehicle.robot_model(math.pi / 2, 0.0)
    assert m.m_vehicle_kg == 1.442 and m.arm is None


def test_precedence_toml_env_cli(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "gs.toml"
    f.write_text('data_dir = "/tmp/x"\n[loop]\nrate_hz = 50\n[gains]\nkb = 0.4\n'
                 '[link]\nurl = "udpout:127.0.0.2:14550"\n')
    s = load_settings(f)
    assert s.loop.rate_hz == 50.0 and s.gains.kb == 0.4 and s.link.url == "udpout:127.0.0.2:14550"
    monkeypatch.setenv("GS_LOOP__RATE_HZ", "70")
    s = load_settings(f)
    assert s.loop.rate_hz == 70.0 and s.gains.kb == 0.4  # env beats the file, the rest stays
    s = load_settings(f, overrides_to_dict(["loop.rate_hz=100", "gains.ky=1"]))
    assert s.loop.rate_hz == 100.0 and s.gains.ky == 1.0 and s.gains.kb == 0.4  # CLI beats env
    monkeypatch.setenv("GS_CONFIG", str(f))
    assert load_settings().gains.kb == 0.4


def test_cli_arguments_and_explicit_flags_win() -> None:
    p = argparse.ArgumentParser()
    add_settings_arguments(p)
    args = p.parse_args(["--set", "link.url=udpin:0.0.0.0:1", "--set", "safety.fence_upper_m=[1,1,2]"])
    s = settings_from_args(args, {"link": {"url": "tcp:127.0.0.1:5760"}})
    assert s.link.url == "tcp:127.0.0.1:5760" and s.safety.fence_upper_m == (1.0, 1.0, 2.0)


@pytest.mark.parametrize(("over", "needle"), [
    ({"gains": {"k_tilde": 2.0}}, "sigma_tilde<=1"),
    ({"gains": {"kb": 5.0}}, "4.2.36"),
    ({"gains": {"ks": 0.0}}, "ks"),
    ({"loop": {"rate_hz": -1}}, "rate_hz"),
    ({"safety": {"fence_lower_m": [0, 0, 0], "fence_upper_m": [1, -1, 1]}}, "fence_lower_m[y]"),
    ({"safety": {"mocap_timeout_s": 0}}, "mocap_timeout_s"),
    ({"safety": {"touchdown_thrust_ratio": 1.0}}, "touchdown_thrust_ratio"),  # 1: any hover would be "supported"
    ({"safety": {"touchdown_spool_s": 0}}, "touchdown_spool_s"),  # 0: the motors cut at the first contact
    ({"vehicle": {"m_vehicle_kg": -1}}, "m_vehicle_kg"),
    ({"loop": {"rate": 5}}, "rate"),  # unknown key: a typo is an error, not ignored
])
def test_invalid_settings_name_the_field(over: dict, needle: str) -> None:
    with pytest.raises(ValidationError) as ei:
        load_settings(None, over)
    assert needle in str(ei.value)


def test_missing_file_and_bad_override() -> None:
    with pytest.raises(FileNotFoundError):
        load_settings("/nonexistent/gs.toml")
    with pytest.raises(ValueError, match="section.key=value"):
        parse_override("loop.rate_hz")
    assert parse_override("link.url=udpin:0.0.0.0:14550") == (["link", "url"], "udpin:0.0.0.0:14550")
    assert parse_override("loop.rate_hz=100") == (["loop", "rate_hz"], 100)


def test_serve_mocap_sources() -> None:
    assert mocap_override("udp") == {"kind": "udp"}
    assert mocap_override("udp:0.0.0.0:6000") == {"kind": "udp", "address": "0.0.0.0:6000"}
    assert mocap_override("qualisys:192.168.1.10") == {"kind": "qualisys", "address": "192.168.1.10"}
    assert mocap_override("vicon:10.0.0.2") == {"kind": "motioncapture", "address": "vicon:10.0.0.2"}
    for bad in ("qualisys", "nope:1.2.3.4"):
        with pytest.raises(ValueError):
            mocap_override(bad)
    s = load_settings(None, {"mocap": mocap_override("optitrack:10.0.0.5")})
    assert s.mocap.kind.value == "motioncapture" and s.mocap.address == "optitrack:10.0.0.5"
