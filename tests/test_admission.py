"""Admission of setpoints and commands: every kind of bad input, rejected with its reason."""

from __future__ import annotations

import json

import pytest

from youbot_hil.control.tracking import LimitsConfig
from youbot_hil.protocol.messages import Command, Setpoint
from youbot_hil.transport.admission import Admission, Rejection, SetpointsConfig

KEY = "youbot/r1/setpoint"


def adm(**kw: object) -> Admission:
    return Admission(SetpointsConfig(**kw), LimitsConfig())  # type: ignore[arg-type]


def circle(**kw: object) -> bytes:
    return json.dumps({"seq": 7, "target": {"kind": "circle", **kw}}).encode()


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b'{"target": {"kind": "pose", "position": [NaN, 0, 0.5]}}', "finite number"),
        (b'{"target": {"kind": "pose", "position": [Infinity, 0, 0.5]}}', "finite number"),
        (b'{"target": {"kind": "pose", "position": [1e308, 0, 0.5]}}', "outside the workspace"),
        (b'{"target": {"kind": "pose", "position": ["a", 0, 0.5]}}', "valid number"),
        (b'{"target": {"kind": "pose"}}', "Field required"),
        (b'{"target": {"kind": "pose", "position": [0, 0, 0.5]}, "extra": 1}', "Extra inputs are not permitted"),
        (b'{"target": {"kind": "teleport"}}', "does not match any of the expected tags"),
        (b'{"target": {"kind": "pose", "position": [9, 0, 0.5]}}', "x = 9 m is outside the workspace"),
        (b'{"target": {"kind": "pose", "position": [0, 0, 0.5], "speed": 3}}', "pose speed 3 m/s exceeds"),
        (circle(radius=1e308), "less than or equal to 10"),
        (circle(radius=0.5, laps=20, duration=10), "circle speed"),
        (circle(center=[4.8, 0], radius=0.5), "outside the workspace"),
        (b"{not json", "Invalid JSON"),
        (b"", "Invalid JSON"),
        (b"[1, 2, 3]", "Input should be an object"),
        (
            json.dumps(
                {
                    "target": {
                        "kind": "waypoints",
                        "points": [{"t": 0, "position": [0, 0, 0.5]}, {"t": 0.1, "position": [1, 0, 0.5]}],
                    }
                }
            ).encode(),
            "speed 10 m/s exceeds",
        ),
        (
            json.dumps(
                {
                    "target": {
                        "kind": "waypoints",
                        "points": [{"t": 1, "position": [0, 0, 0.5]}, {"t": 1, "position": [0.1, 0, 0.5]}],
                    }
                }
            ).encode(),
            "times must increase",
        ),
    ],
)
def test_bad_setpoints_are_rejected_with_a_reason(payload: bytes, reason: str) -> None:
    r = adm().setpoint(KEY, payload, 0.0)
    assert isinstance(r, Rejection)
    assert reason in r.reason, r.reason


def test_rejection_carries_the_senders_seq_when_it_can() -> None:
    r = adm().setpoint(KEY, circle(radius=0.5, laps=20, duration=10), 0.0)
    assert isinstance(r, Rejection) and r.seq == 7


def test_one_megabyte_is_rejected_before_parsing() -> None:
    big = b'{"target": {"kind": "hold"}, "pad": "' + b"x" * 1_000_000 + b'"}'
    r = adm().setpoint(KEY, big, 0.0)
    assert isinstance(r, Rejection)
    assert "exceeds 65536" in r.reason


def test_flood_is_rate_limited_per_key_and_estop_never_is() -> None:
    a = adm(rate_limit_hz=50.0, rate_burst=10)
    ok = b'{"target": {"kind": "hold"}}'
    results = [a.setpoint(KEY, ok, i * 1e-4) for i in range(10_000)]  # 10,000 in one second
    accepted = [r for r in results if isinstance(r, Setpoint)]
    assert 10 <= len(accepted) <= 10 + 50 + 1
    assert all(r.rate_limited for r in results if isinstance(r, Rejection))
    for i in range(100):  # a flood of estops: every one passes
        assert isinstance(a.command("youbot/r1/cmd", b'{"command": "estop"}', 0.5 + i * 1e-5), Command)


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b'{"command": "selfdestruct"}', "Input should be 'activate'"),
        (b'{"command": "controller"}', "'controller' is given with, and only with"),
        (b'{"command": "activate", "controller": "stkf"}', "'controller' is given with, and only with"),
        (b'{"command": "controller", "controller": "oracle"}', "Input should be 'stkf'"),
        (b'{"cmd": "activate"}', "Field required"),
    ],
)
def test_bad_commands_are_rejected(payload: bytes, reason: str) -> None:
    r = adm().command("youbot/r1/cmd", payload, 0.0)
    assert isinstance(r, Rejection)
    assert reason in r.reason, r.reason
