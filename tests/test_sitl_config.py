"""World/SITL config: one WorldConfig from TOML, CLI overrides, PX4 port layout, errors name the field."""

from __future__ import annotations

import argparse

import pytest

from mavkit.errors import ConfigError
from mavsim.config import load_world_config
from mavsim.world import WorldConfig
from sitl.config import SitlConfig, add_sitl_arguments, config_from_args, load_sitl_config

TOML = """
physics_rate_hz = 400
[marker]
size_m = 0.4
centre_ne_m = [1.5, -2.0]
yaw_deg = 30
[ground]
texture = "grass"
[wind]
speed_mps = 2
from_deg = 90
gust_std_mps = 0.3
[home]
lat_deg = 52.0
lon_deg = 4.5
alt_m = 10
[sitl]
seed = 7
speed = 5
start_ned_m = [1, 2, 0]
[sitl.battery]
capacity_mah = 3000
cells = 3
"""


def _write(tmp_path, text):
    p = tmp_path / "world.toml"
    p.write_text(text)
    return p


def test_load_world_config_is_the_shared_worldconfig(tmp_path):
    w = load_world_config(_write(tmp_path, TOML))
    assert type(w) is WorldConfig
    assert w.physics_rate_hz == 400 and w.marker.size_m == 0.4 and w.marker.centre_ne_m == (1.5, -2.0)
    assert w.ground.texture == "grass" and w.wind.speed_mps == 2.0 and w.wind.gust_std_mps == 0.3
    assert (w.home.lat_deg, w.home.lon_deg, w.home.alt_m) == (52.0, 4.5, 10.0)
    assert w.camera == WorldConfig().camera  # untouched tables keep the defaults
    assert load_world_config(None) == WorldConfig()


def test_sitl_table_and_battery(tmp_path):
    c = load_sitl_config(_write(tmp_path, TOML))
    assert c.world == load_world_config(tmp_path / "world.toml")
    assert c.seed == 7 and c.speed == 5.0 and c.start_ned_m == (1.0, 2.0, 0.0)
    assert c.battery.capacity_mah == 3000 and c.battery.cells == 3


@pytest.mark.parametrize("text, field", [
    ("[marker]\nsize_mm = 1\n", "marker.size_mm"),
    ("[marker]\nsize_m = -1\n", "marker.size_m"),
    ("[ground]\ntexture = 'lava'\n", "ground.texture"),
    ("physics_rate_hz = 190\n", "physics_rate_hz"),
    ("[sitl]\nspeed = -1\n", "sitl.speed"),
    ("[sitl.battery]\ncells = 0\n", "sitl.battery.cells"),
    ("[home]\nlat_deg = 123\n", "home"),
    ("this is = not toml = \n", "invalid TOML"),
])
def test_errors_name_the_field(tmp_path, text, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_sitl_config(_write(tmp_path, text))


def test_cli_overrides_file(tmp_path):
    p = argparse.ArgumentParser()
    add_sitl_arguments(p)
    args = p.parse_args(["--world", str(_write(tmp_path, TOML)), "--speed", "3", "--instance", "2",
                         "--marker-ne", "0.5", "0.5", "--marker-size", "0.6", "--wind-speed", "1",
                         "--home", "1", "2", "3", "--ground-texture", "checker", "--battery-capacity-mah", "1000",
                         "--start-ned", "0", "0", "-3"])
    c = config_from_args(args)
    assert c.speed == 3 and c.instance == 2 and c.system_id == 3 and c.seed == 7
    assert c.world.marker.centre_ne_m == (0.5, 0.5) and c.world.marker.size_m == 0.6
    assert c.world.marker.pad_size_m >= 0.6 and c.world.wind.speed_mps == 1 and c.world.wind.from_deg == 90
    assert (c.world.home.lat_deg, c.world.home.alt_m) == (1.0, 3.0) and c.world.ground.texture == "checker"
    assert c.battery.capacity_mah == 1000 and c.battery.cells == 3 and c.start_ned_m == (0.0, 0.0, -3.0)


def test_px4_port_layout():
    assert SitlConfig().ports() == {"api": (14580, 14540), "gcs": (18570, 14550), "gt": (19450, 19410)}
    c = SitlConfig(instance=3, gcs_port=0, gt_port=0)
    assert c.ports() == {"api": (14583, 14543)} and c.system_id == 4


def test_url_to_instance_and_sysid_have_one_home():
    from mavproto.ports import companion_url, instance_for_url, sysid_for_instance

    for n in (0, 3, 39):
        assert instance_for_url(companion_url(n)) == n
        assert sysid_for_instance(n) == n + 1
    assert instance_for_url("serial:///dev/ttyACM0:57600") is None and instance_for_url("udpin://0.0.0.0:9") is None
