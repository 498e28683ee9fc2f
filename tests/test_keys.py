"""Key expressions: builders and parse are inverse, bad chunks are refused by name."""

from __future__ import annotations

import string

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import keys
from protocol.errors import ProtocolError

chunks = st.text(string.ascii_letters + string.digits + "_-.:+", min_size=1, max_size=16)


@settings(max_examples=100, deadline=None)
@given(ns=chunks, scene=chunks, person=chunks, robot=chunks, service=chunks)
def test_build_parse_round_trip(ns, scene, person, robot, service):
    cases = [
        (keys.skeleton(ns, scene, person), keys.ParsedKey(ns, "skeleton", scene=scene, person=person)),
        (keys.external_skeleton(ns, scene, person), keys.ParsedKey(ns, "external", scene=scene, person=person)),
        (keys.forecast(ns, scene), keys.ParsedKey(ns, "forecast", scene=scene)),
        (keys.intent(ns, scene), keys.ParsedKey(ns, "intent", scene=scene)),
        (keys.robot_target(ns, robot), keys.ParsedKey(ns, "target", robot=robot)),
        (keys.robot_command(ns, robot), keys.ParsedKey(ns, "command", robot=robot)),
        (keys.robot_state(ns, robot), keys.ParsedKey(ns, "state", robot=robot)),
        (keys.stats(ns, service), keys.ParsedKey(ns, "stats", service=service)),
        (keys.health(ns, service), keys.ParsedKey(ns, "health", service=service)),
    ]
    for key, expected in cases:
        assert keys.parse(key) == expected
        assert key.startswith(f"echo/{ns}/")


def test_concrete_keys_match_the_documented_table():
    assert keys.skeleton("demo", "s0", "p0") == "echo/demo/scene/s0/human/p0/skeleton"
    assert keys.external_skeleton("demo", "s0", "p0") == "echo/demo/scene/s0/human/p0/external"
    assert keys.forecast("demo", "s0") == "echo/demo/scene/s0/forecast"
    assert keys.intent("demo", "s0") == "echo/demo/scene/s0/intent"
    assert keys.robot_target("demo", "tiago_dual") == "echo/demo/robot/tiago_dual/target"
    assert keys.robot_command("demo", "jvrc1") == "echo/demo/robot/jvrc1/command"
    assert keys.robot_state("demo", "jvrc1") == "echo/demo/robot/jvrc1/state"
    assert keys.stats("demo", "forecast") == "echo/demo/stats/forecast"
    assert keys.health("demo", "forecast") == "echo/demo/health/forecast"
    templates = [row[0] for row in keys.KEY_TABLE]
    assert len(templates) == 9 and all(t.startswith("echo/<ns>/") for t in templates)
    # Each template, filled in, parses to a kind: the table and parse agree.
    filled = [t.replace("<ns>", "n").replace("<scene>", "s").replace("<person>", "p")
              .replace("<robot>", "r").replace("<service>", "v") for t in templates]
    assert sorted(keys.parse(k).kind for k in filled) == sorted(
        ["skeleton", "external", "forecast", "intent", "target", "command", "state", "stats", "health"])


def test_wildcards_cover_their_streams():
    assert keys.everything("demo") == "echo/demo/**"
    assert keys.all_skeletons("demo") == "echo/demo/scene/*/human/*/skeleton"
    assert keys.all_skeletons("demo", "s0") == "echo/demo/scene/s0/human/*/skeleton"
    assert keys.all_external_skeletons("demo") == "echo/demo/scene/*/human/*/external"
    assert keys.all_forecasts("demo") == "echo/demo/scene/*/forecast"
    assert keys.all_intents("demo") == "echo/demo/scene/*/intent"
    assert keys.all_stats("demo") == "echo/demo/stats/*"
    assert keys.all_health("demo") == "echo/demo/health/*"


def test_wildcard_keys_intersect_concrete_keys_in_zenoh():
    import zenoh
    ke = zenoh.KeyExpr
    assert ke(keys.everything("n")).intersects(ke(keys.robot_command("n", "r")))
    assert ke(keys.all_skeletons("n")).intersects(ke(keys.skeleton("n", "s", "p")))
    assert not ke(keys.all_skeletons("n")).intersects(ke(keys.external_skeleton("n", "s", "p")))
    assert not ke(keys.everything("n")).intersects(ke(keys.forecast("other", "s")))
    assert ke(keys.all_health("n")).intersects(ke(keys.health("n", "smooth")))


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "**", "$x", "what?", "#1", "a@b", "with space", None, 3])
def test_invalid_chunks_are_refused_naming_the_chunk(bad):
    for build, field in [
        (lambda v: keys.namespace_root(v), "namespace"),
        (lambda v: keys.skeleton("n", v, "p"), "scene"),
        (lambda v: keys.skeleton("n", "s", v), "person"),
        (lambda v: keys.forecast("n", v), "scene"),
        (lambda v: keys.robot_command("n", v), "robot"),
        (lambda v: keys.stats("n", v), "service"),
        (lambda v: keys.health(v, "svc"), "namespace"),
    ]:
        with pytest.raises(ProtocolError) as info:
            build(bad)
        assert info.value.field == field
    with pytest.raises(ProtocolError):
        keys.check_chunk("scene", bad)


def test_wildcard_helpers_validate_a_given_scene():
    with pytest.raises(ProtocolError) as info:
        keys.all_skeletons("n", "a/b")
    assert info.value.field == "scene"


@pytest.mark.parametrize(
    "key",
    [
        "", "echo", "echo/n", "other/n/stats/x", "echo/n/stats", "echo/n/stats/x/y", "echo/n/scene/s/human/p/pose",
        "echo/n/scene/s/human/p", "echo/n/scene/s/forecast/extra", "echo/n/robot/r/pose", "echo/n/unknown/x",
        "echo/n/scene/*/forecast", "echo/n/scene/s/human/**/skeleton", "echo//scene/s/forecast",
        "echo/n/robot//target", "echo/*/stats/x", "echo/n/stats/$x",
    ],
)
def test_parse_refuses_keys_outside_the_contract(key):
    with pytest.raises(ProtocolError):
        keys.parse(key)


def test_parse_errors_name_the_bad_chunk():
    with pytest.raises(ProtocolError) as info:
        keys.parse("echo/n/scene/*/human/p/skeleton")
    assert info.value.field == "scene"
    with pytest.raises(ProtocolError) as info:
        keys.parse("echo/n/robot/r/pose")
    assert info.value.field == "key"


def test_relative_and_with_namespace_are_the_one_place_prefixes_are_handled():
    k = keys.robot_target("ns1", "tiago_dual")
    assert keys.relative(k) == keys.relative(k, "ns1") == "robot/tiago_dual/target"
    assert keys.relative(k, "other") == k  # another namespace's key is named in full
    assert keys.relative("not/ours") == "not/ours"
    moved = keys.with_namespace(k, "ns2")
    assert moved == keys.robot_target("ns2", "tiago_dual") and keys.parse(moved).ns == "ns2"
    with pytest.raises(ProtocolError, match="not under echo/<ns>/"):
        keys.with_namespace("ros/joint_states", "ns2")
    with pytest.raises(ProtocolError, match="namespace"):
        keys.with_namespace(k, "bad/ns")
