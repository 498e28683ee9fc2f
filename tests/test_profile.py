"""Deploy profiles: shipped profiles load; bad ones fail naming file, key and expectation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from helpers import REPO_ROOT, profile_dict
from services.profile import ForecastConfig, ProfileError, load_profile, profile_from_dict
from services.runtime import zenoh_config

DEPLOY = REPO_ROOT / "deploy"


@pytest.mark.parametrize("name", ["demo.yaml", "jvrc1.yaml", "replay.yaml", "multihost.yaml"])
def test_shipped_profiles_load(name):
    p = load_profile(DEPLOY / name)
    assert p.namespace and p.scenes and p.robot is not None
    assert p.robot.scene in p.scene_ids()
    assert "router" in p.services and p.zenoh.router
    assert not p.zenoh.multicast


def test_demo_profile_shape():
    p = load_profile(DEPLOY / "demo.yaml")
    assert p.zenoh.mode == "peer" and p.zenoh.listen == ["tcp/127.0.0.1:0"]
    assert [s.persons for s in p.scenes] == [["p0", "p1"]]
    assert (p.robot.name, p.robot.stands_in_for) == ("tiago_dual", "p1")
    assert {c.kind for c in p.services.values()} == {"router", "ingest", "forecast", "retarget", "smooth", "sim", "recorder"}
    assert p.services["smooth"].rate_hz == 200.0 and p.services["smooth"].stale_after_ms == 300.0
    assert json.loads(zenoh_config(p.zenoh).get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]


def test_multihost_workers_split_scenes_and_hosts():
    p = load_profile(DEPLOY / "multihost.yaml")
    a = p.select_scenes(p.services["forecast_a"].scenes)
    b = p.select_scenes(p.services["forecast_b"].scenes)
    assert isinstance(p.services["forecast_a"], ForecastConfig)
    assert {s.id for s in a}.isdisjoint({s.id for s in b})
    assert sorted(s.id for s in a + b) == sorted(p.scene_ids()) and len(p.scenes) == 8
    assert p.services_for_host("gpu1") == ["forecast_a"]
    assert p.services_for_host(None) == list(p.services)
    with pytest.raises(ProfileError, match="hosts: an entry for host 'nope'"):
        p.services_for_host("nope")


def test_overrides_are_yaml_typed(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(profile_dict("ns1", 7000, {"router": {}, "ingest": {}, "forecast": {}})))
    p = load_profile(path, ["services.ingest.rate_hz=15", "zenoh.multicast=true", "services.forecast.scenes=[s0]",
                            "namespace=other", "services.ingest.source=synthetic?n=2"])
    assert p.services["ingest"].rate_hz == 15.0 and isinstance(p.services["ingest"].rate_hz, float)
    assert p.zenoh.multicast is True and p.namespace == "other"
    assert p.services["forecast"].scenes == ["s0"]
    assert p.services["ingest"].source == "synthetic?n=2"
    # a new service through --set
    p2 = load_profile(path, ["services.retarget.checkpoint=x.pt"])
    assert p2.services["retarget"].checkpoint == "x.pt"


def test_scene_forms():
    single = profile_from_dict({"namespace": "a", "scene": {"id": "s9", "persons": ["p0"]}})
    assert [(s.id, s.persons) for s in single.scenes] == [("s9", ["p0"])]
    many = profile_from_dict({"namespace": "a", "scenes": {"count": 5, "persons": ["a", "b"]}})
    assert many.scene_ids() == ["s0", "s1", "s2", "s3", "s4"]
    assert [s.id for s in many.select_scenes("shard 1/2")] == ["s1", "s3"]
    assert [s.id for s in many.select_scenes(["s4", "s0"])] == ["s4", "s0"]


def _bad(tmp_path: Path, raw, overrides=None):
    path = tmp_path / "bad.yaml"
    path.write_text(raw if isinstance(raw, str) else yaml.safe_dump(raw))
    with pytest.raises(ProfileError) as info:
        load_profile(path, overrides)
    assert str(path) in str(info.value)
    return info.value


def _base(**changes):
    raw = profile_dict("ns", 7447, {"router": {}, "ingest": {}, "forecast": {}, "retarget": {}, "smooth": {}})
    raw.update(changes)
    return raw


@pytest.mark.parametrize("raw, key, expected", [
    ("namespace: [", "<yaml>", "valid YAML"),
    ("- a\n- b\n", "<root>", "a mapping"),
    ({"scenes": [{"id": "s0"}]}, "namespace", "required"),
    (_base(namespace="has/slash"), "namespace", "invalid key chunk"),
    (_base(colour="red"), "colour", "unknown key"),
    (_base(zenoh={"mode": "mesh"}), "zenoh.mode", "one of ['peer', 'client', 'router']"),
    (_base(zenoh={"router": "localhost:7447"}), "zenoh.router", "a zenoh endpoint"),
    (_base(zenoh={"router": "tcp/127.0.0.1:1", "listen": "tcp/x:1", "multicast": "no"}), "zenoh.multicast", "true or false"),
    (_base(zenoh={"mode": "client"}), "zenoh.connect", "client mode needs a router"),
    (_base(zenoh={"mode": "peer"}), "zenoh.router", "an endpoint for the router service"),
    (_base(scenes=[]), "scenes", "at least one scene"),
    (_base(scenes=[{"id": "s0"}, {"id": "s0"}]), "scenes[1].id", "unique"),
    (_base(scenes=[{"id": "s0", "persons": ["a", "b", "c"]}]), "scenes[0].persons", "1 or 2 persons"),
    (_base(scenes={"count": 0}), "scenes.count", ">= 1"),
    (_base(robot={"name": "tiago_dual", "stands_in_for": "p7"}), "robot.stands_in_for", "a person of some scene"),
    (_base(robot={"stands_in_for": "p1"}), "robot.name", "required"),
    (_base(robot=None), "robot", "retarget/smooth/sim/ros2 services need one"),
    (_base(services={"router": {}, "frobnicate": {}}), "services.frobnicate", "a service kind"),
    (_base(services={"router": {}, "ingest": {"rate": 30}}), "services.ingest.rate", "unknown key"),
    (_base(services={"router": {}, "ingest": {"rate_hz": "fast"}}), "services.ingest.rate_hz", "a number"),
    (_base(services={"router": {}, "ingest": {"rate_hz": 0}}), "services.ingest.rate_hz", "a positive number"),
    (_base(services={"router": {}, "forecast": {"scenes": "half"}}), "services.forecast.scenes", "shard k/n"),
    (_base(services={"router": {}, "forecast": {"scenes": "shard 2/2"}}), "services.forecast.scenes", "0 <= k < n"),
    (_base(services={"router": {}, "forecast": {"scenes": ["s0", "s5"]}}), "services.forecast.scenes[1]", "a scene id"),
    (_base(services={"router": {}, "forecast": {"max_batch": 0}}), "services.forecast.max_batch", ">= 1"),
    (_base(services={"router": {}, "smooth": {"limits": [1, 2]}}), "services.smooth.limits", "a mapping"),
    (_base(hosts={"h1": ["router", "ghost"]}), "hosts.h1[1]", "a service of this profile"),
])
def test_bad_profiles_name_the_key(tmp_path, raw, key, expected):
    err = _bad(tmp_path, raw)
    assert err.key == key, str(err)
    assert expected in err.expected, str(err)


@pytest.mark.parametrize("override, key", [
    ("services.ingest.rate_hz", "--set services.ingest.rate_hz"),
    ("=3", "--set =3"),
    ("a..b=1", "--set a..b=1"),
    ("zenoh.mode.x=1", "zenoh.mode"),
    ("services.ingest.rate_hz=-1", "services.ingest.rate_hz"),
])
def test_bad_overrides(tmp_path, override, key):
    err = _bad(tmp_path, _base(), [override])
    assert err.key == key, str(err)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ProfileError, match="nope.yaml: <file>"):
        load_profile(tmp_path / "nope.yaml")


def test_every_problem_of_a_file_is_reported_at_once(tmp_path):
    raw = _base(colour="red", zenoh={"router": "tcp/127.0.0.1:7447", "multicast": "no"},
                services={"router": {}, "ingest": {"rate_hz": 0, "rate": 3}, "forecast": {"max_batch": "many"}})
    err = _bad(tmp_path, raw)
    keys = [k for k, _ in err.problems]
    assert sorted(keys) == sorted(["colour", "zenoh.multicast", "services.ingest.rate_hz", "services.ingest.rate",
                                   "services.forecast.max_batch"]), str(err)
    lines = str(err).splitlines()
    assert len(lines) == 5 and all(line.startswith(f"{tmp_path / 'bad.yaml'}: ") for line in lines)
    assert any(line.endswith("services.ingest.rate_hz: a positive number, got 0") for line in lines)


def test_duplicate_yaml_keys_are_refused(tmp_path):
    text = "namespace: a\nscenes: [{id: s0}]\nservices:\n  ingest: {rate_hz: 30}\n  ingest: {rate_hz: 10}\n"
    err = _bad(tmp_path, text)
    assert err.key == "<yaml>" and "duplicate key 'ingest'" in err.expected and "line 5" in err.expected


def test_a_service_kind_is_one_declaration():
    from services.profile import CONFIG_FOR_KIND, SERVICE_KINDS
    assert set(SERVICE_KINDS) >= {"router", "ingest", "forecast", "retarget", "smooth", "recorder", "monitor"}
    assert all(cls.KIND == kind for kind, cls in CONFIG_FOR_KIND.items())


def _two_robots(robots=None, **changes):
    raw = _base(scenes=[{"id": "s0", "persons": ["p0", "p1"]}, {"id": "s1", "persons": ["p0", "p1"]}], **changes)
    del raw["robot"]
    raw["robots"] = robots if robots is not None else [
        {"name": "tiago_dual", "stands_in_for": "p1", "scene": "s0"}, {"name": "jvrc1", "stands_in_for": "p1", "scene": "s1"}]
    return raw


def test_robots_list_is_the_many_robot_form_of_robot():
    p = profile_from_dict(_two_robots())
    assert [(r.name, r.scene, r.stands_in_for) for r in p.robots] == [("tiago_dual", "s0", "p1"), ("jvrc1", "s1", "p1")]
    _, robots = p.robots_service("smooth", type(p.services["smooth"]))
    assert robots == p.robots
    with pytest.raises(ProfileError, match="robots: one robot for this caller; the profile lists 2"):
        p.robot  # noqa: B018  (one-robot callers must not silently get the first)
    with pytest.raises(ProfileError, match=r"services\.smooth: drives one robot; the profile lists 2 \(robots:\)"):
        p.robot_service("smooth", type(p.services["smooth"]))
    one = profile_from_dict(_base())
    assert one.robots == [one.robot] and one.robot.scene == "s0"


@pytest.mark.parametrize("raw, key, expected", [
    ({**_two_robots(), "robot": {"name": "tiago_dual", "stands_in_for": "p1"}}, "robots", "either `robot` or `robots`"),
    (_two_robots([]), "robots", "a list of {name, stands_in_for, scene, urdf}"),
    (_two_robots({"name": "jvrc1"}), "robots", "a list of"),
    (_two_robots([{"name": "jvrc1", "stands_in_for": "p1", "scene": "s0"},
                  {"name": "jvrc1", "stands_in_for": "p0", "scene": "s1"}]), "robots[1].name", "a unique robot name"),
    (_two_robots([{"name": "jvrc1", "stands_in_for": "p1", "scene": "s1"},
                  {"name": "tiago_dual", "stands_in_for": "p1", "scene": "s1"}]), "robots[1].stands_in_for",
     "a person no other robot stands in for (p1 of scene s1 is jvrc1's)"),
    (_two_robots([{"name": "jvrc1", "stands_in_for": "p1"}, {"name": "tiago_dual", "stands_in_for": "p1"}]),
     "robots[1].stands_in_for", "p1 of scene s0 is jvrc1's"),  # both default to the first scene with p1
    (_two_robots([{"name": "jvrc1", "stands_in_for": "p1", "scene": "s7"}]), "robots[0].scene", "a scene id"),
    (_two_robots([{"name": "jvrc1", "stands_in_for": "p9", "scene": "s1"}]), "robots[0].stands_in_for",
     "a person of scene s1 (['p0', 'p1']), got 'p9'"),
    (_two_robots([{"name": "jvrc1", "stands_in_for": "p1"}, {"stands_in_for": "p0"}]), "robots[1].name", "required"),
    (_two_robots(services={"router": {}, "smooth": {}, "sim": {}}), "services.sim",
     "drives one robot; the profile lists 2 (robots:)"),
    (_two_robots(services={"router": {}, "bridge": {"kind": "ros2"}}), "services.bridge", "drives one robot"),
    (_two_robots(services={"router": {}, "forecast": {"hri": "shared"}}), "services.forecast.hri", "drives one robot"),
])
def test_bad_robots_name_the_key(tmp_path, raw, key, expected):
    err = _bad(tmp_path, raw)
    assert err.key == key, str(err)
    assert expected in err.expected, str(err)
