#!/usr/bin/env python3
"""Drive a youBot through its daemon with plain Zenoh: activate, the probe, the paper's circle, deactivate.

A client written from docs/api.md alone: it imports nothing of youbot_hil, only eclipse-zenoh and
the standard library. It connects as a Zenoh client to one endpoint with scouting off, waits for
the robot's liveliness token ``youbot/<robot>/alive``, sends ``activate`` on ``…/cmd``, waits for
the event whose ``detail.seq`` is its command's and then, if the robot probes (``phase`` probing in
the state telemetry), for the ``probe done`` event, sends the circle on ``…/setpoint``, prints what
the daemon answered and some state telemetry, and sends ``deactivate``. Whatever goes wrong after
the robot was activated, it deactivates it before it exits. Exit 0 when everything was accepted, 1
otherwise (with the reason), 2 on bad usage.

    python examples/zenoh_circle.py --connect tcp/127.0.0.1:7447 --robot youbot1
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import time
from collections.abc import Callable
from typing import Any

import zenoh


class ClientError(Exception):
    """What did not happen; str() is the line to print."""


class Robot:
    """One robot's keys, through one client session."""

    def __init__(self, session: zenoh.Session, robot: str, timeout_s: float) -> None:
        self.session = session
        self.root = f"youbot/{robot}"
        self.timeout_s = timeout_s
        ring = zenoh.handlers.RingChannel
        self.events = session.declare_subscriber(f"{self.root}/event", ring(1024))
        self.states = session.declare_subscriber(f"{self.root}/telemetry/state", ring(64))

    def wait_alive(self) -> None:
        """Until the daemon's liveliness token is there."""
        key = f"{self.root}/alive"
        end = time.monotonic() + self.timeout_s
        while time.monotonic() < end:
            if any(r.ok is not None for r in self.session.liveliness().get(key, timeout=1.0)):
                return
            time.sleep(0.2)
        raise ClientError(f"no daemon: no liveliness token {key} within {self.timeout_s:g} s")

    def first(self, sub: zenoh.Subscriber[Any], match: Callable[[dict[str, Any]], bool], what: str) -> dict[str, Any]:
        """The first message of a subscriber that matches, within the timeout."""
        end = time.monotonic() + self.timeout_s
        while time.monotonic() < end:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.005)
                continue
            doc: dict[str, Any] = json.loads(sample.payload.to_bytes())
            if match(doc):
                return doc
        raise ClientError(f"no {what} within {self.timeout_s:g} s")

    def wait_event(self, match: Callable[[dict[str, Any]], bool], what: str) -> dict[str, Any]:
        """The first event that matches, within the timeout."""
        return self.first(self.events, match, what)

    def send(self, suffix: str, model: str, doc: dict[str, Any], priority: zenoh.Priority) -> dict[str, Any]:
        """Put doc with a seq of our own; the daemon's event about it (ClientError if it refused it)."""
        seq = random.randrange(1, 2**31)
        self.session.put(
            f"{self.root}/{suffix}",
            json.dumps({**doc, "seq": seq, "stamp": time.time()}),
            encoding=zenoh.Encoding.APPLICATION_JSON.with_schema(model),
            priority=priority,
            congestion_control=zenoh.CongestionControl.BLOCK,
            express=True,
        )
        event = self.wait_event(lambda e: e.get("detail", {}).get("seq") == seq, f"answer to {suffix} seq {seq}")
        print(f"answer to {suffix} seq {seq}: [{event['kind']}] {event['message']}", flush=True)
        if event["kind"] in ("rejected", "fault"):
            raise ClientError(f"{suffix} refused: {event.get('reason')}")
        return event

    def command(self, command: str) -> dict[str, Any]:
        """A command, at real-time priority."""
        return self.send("cmd", "Command", {"command": command}, zenoh.Priority.REAL_TIME)

    def first_phase(self) -> str:
        """The phase of the first state telemetry of the active robot that moves (probing or tracking)."""
        s = self.first(
            self.states,
            lambda s: s["lifecycle"] == "active" and s["phase"] in ("probing", "tracking"),
            "state of a robot that probes or tracks",
        )
        return str(s["phase"])

    def watch(self, seconds: float, every_s: float) -> int:
        """Print state telemetry every every_s of the daemon's time, for seconds of it; how many were seen."""
        while self.states.try_recv() is not None:  # from now on
            pass
        first = shown = None
        seen = 0
        end = time.monotonic() + seconds + self.timeout_s
        while time.monotonic() < end:
            sample = self.states.try_recv()
            if sample is None:
                time.sleep(0.005)
                continue
            s = json.loads(sample.payload.to_bytes())
            seen += 1
            first = s["t"] if first is None else first
            if shown is None or s["t"] - shown >= every_s:
                shown = s["t"]
                err_mm = 1e3 * math.dist(s["chi"], s["chi_d"])
                chi = " ".join(f"{v:+.3f}" for v in s["chi"])
                print(f"state t={s['t'] - first:5.2f} s {s['phase']:8} chi=({chi}) m |e|={err_mm:6.1f} mm", flush=True)
            if s["t"] - first >= seconds:
                return seen
        raise ClientError(f"state telemetry stopped: {seen} messages")


def run(args: argparse.Namespace) -> None:
    config = {
        "mode": "client",
        "connect": {"endpoints": [args.connect]},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
    }
    try:
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
    except zenoh.ZError as err:
        raise ClientError(f"cannot connect to {args.connect}: {err}") from None
    try:
        robot = Robot(session, args.robot, args.timeout)
        robot.wait_alive()
        print(f"{robot.root}: the daemon is alive", flush=True)
        while robot.states.try_recv() is not None:  # what came before the activation
            pass
        robot.command("activate")
        try:
            if robot.first_phase() == "probing":  # the first activation since start, reset or a new controller
                done = robot.wait_event(lambda e: e.get("reason") == "probe done", "probe done event")
                print(f"event: [{done['kind']}] {done['message']}", flush=True)
            else:
                print("tracking at once: the estimate of the last activation is kept", flush=True)
            circle = {
                "kind": "circle",
                "center": [0.0, 0.0],
                "radius": args.radius,
                "height": args.height,
                "laps": args.laps,
                "duration": args.duration,
            }
            robot.send("setpoint", "Setpoint", {"target": circle}, zenoh.Priority.INTERACTIVE_HIGH)
            print(f"{robot.watch(args.watch_s, 0.5)} state messages in {args.watch_s:g} s", flush=True)
        finally:
            robot.command("deactivate")
    finally:
        session.close()


def main() -> int:
    p = argparse.ArgumentParser(description="drive a youBot through its daemon with plain Zenoh: the paper's circle")
    p.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the daemon's (or the router's) endpoint")
    p.add_argument("--robot", default="youbot1")
    p.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for each answer")
    p.add_argument("--radius", type=float, default=0.5, help="the paper's circle: 0.5 m")
    p.add_argument("--height", type=float, default=0.55, help="the paper's circle: 0.55 m")
    p.add_argument("--laps", type=float, default=2.0, help="the paper's circle: 2")
    p.add_argument("--duration", type=float, default=40.0, help="the paper's circle: 40 s")
    p.add_argument("--watch-s", type=float, default=10.0, help="how long to print state telemetry")
    args = p.parse_args()
    try:
        run(args)
    except ClientError as err:
        print(f"zenoh_circle: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
