"""Throughput, latency and CPU of the socketcand hub with python-can socketcand clients, one process each.

One sender sends bursts of ``--burst`` frames every ``--period`` s (30 frames every 5 ms is the
emulator's 200 Hz cycle, 6,000 frames/s); ``--receivers`` clients receive everything. Each frame carries
its send time (CLOCK_MONOTONIC, shared by all processes), so a receiver measures the one-way latency
from the sender's ``send`` to its own ``recv``. The hub process's CPU comes from /proc. The sender's
lateness against its own deadlines is reported as the floor: the scheduling noise of this machine.

    .venv/bin/python benchmarks/hub_throughput.py --seconds 10 --burst 30 --receivers 2
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import can

from firmware_sim.bus.hub import SocketcandHub
from youbot_hil.infra import procfs
from youbot_hil.infra.stats import percentiles

MARK_ID = 0x7FF  # sent once after the run: receivers stop at it


def cpu_seconds(pid: int) -> float:
    s = procfs.sample(pid)
    return s.cpu_s if s is not None else float("nan")


def role_hub(args: argparse.Namespace) -> None:
    frames = 0

    def count(_msg: can.Message) -> None:
        nonlocal frames
        frames += 1

    with SocketcandHub(port=0) as hub:
        hub.add_observer(count)  # as the emulator's bus-time accounting would
        local = hub.attach("nodes") if args.local_rx else None
        print(json.dumps({"port": hub.port}), flush=True)
        if local is None:
            sys.stdin.read()  # until the parent closes it
        else:  # the emulator's own nodes receive every frame too
            done = threading.Event()

            def wait_for_parent() -> None:
                sys.stdin.read()
                done.set()

            threading.Thread(target=wait_for_parent, daemon=True).start()
            while not done.is_set():
                local.recv(timeout=0.1)
            local.shutdown()
        stats = hub.stats()
    print(json.dumps({"stats": dataclasses.asdict(stats), "observed": frames}), flush=True)


def open_client(args: argparse.Namespace) -> can.BusABC:
    # python-can's client warns for every frame split across its 1024-byte reads, which a stream does.
    logging.getLogger("can.interfaces.socketcand").setLevel(logging.ERROR)
    return can.Bus(interface="socketcand", host="127.0.0.1", port=args.port, channel="can0", tcp_tune=args.tcp_tune)


def role_rx(args: argparse.Namespace) -> None:
    bus = open_client(args)
    print(json.dumps({"ready": True}), flush=True)
    latencies: list[float] = []
    count = 0
    cpu0 = time.process_time()
    while True:
        msg = bus.recv(timeout=30)
        now = time.monotonic_ns()
        if msg is None or msg.arbitration_id == MARK_ID:
            break
        count += 1
        latencies.append((now - int.from_bytes(msg.data, "little")) / 1e3)
    cpu = time.process_time() - cpu0
    bus.shutdown()
    print(json.dumps({"frames": count, "latency_us": percentiles(latencies, ""), "cpu_s": cpu}), flush=True)


def role_tx(args: argparse.Namespace) -> None:
    bus = open_client(args)
    msgs = [can.Message(arbitration_id=0x181 + i, is_extended_id=False, data=bytes(8)) for i in range(args.burst)]
    n_cycles = round(args.seconds / args.period)
    late: list[float] = []
    sent = 0
    start = time.monotonic() + 0.2
    for k in range(n_cycles):
        deadline = start + k * args.period
        delay = deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        late.append((time.monotonic() - deadline) * 1e6)
        for msg in msgs:
            msg.data[:] = time.monotonic_ns().to_bytes(8, "little")
            bus.send(msg)
        sent += len(msgs)
    elapsed = time.monotonic() - start
    time.sleep(0.5)  # let the last frames drain before the marker
    bus.send(can.Message(arbitration_id=MARK_ID, is_extended_id=False))
    bus.shutdown()
    print(json.dumps({"sent": sent, "elapsed_s": elapsed, "deadline_late_us": percentiles(late, "")}), flush=True)


def spawn(role: str, args: argparse.Namespace, port: int = 0) -> subprocess.Popen[str]:
    cmd = [sys.executable, __file__, "--role", role, "--port", str(port), "--seconds", str(args.seconds)]
    cmd += ["--burst", str(args.burst), "--period", str(args.period)]
    cmd += ["--tcp-tune"] if args.tcp_tune else []
    cmd += ["--local-rx"] if args.local_rx else []
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    return subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)


def line(proc: subprocess.Popen[str]) -> dict[str, Any]:
    assert proc.stdout is not None
    while True:
        text = proc.stdout.readline()
        if not text:
            raise RuntimeError(f"process {proc.args!r} ended")
        if text.startswith("{"):
            result: dict[str, Any] = json.loads(text)
            return result


def run(args: argparse.Namespace) -> None:
    hub = spawn("hub", args)
    port = line(hub)["port"]
    rxs = [spawn("rx", args, port) for _ in range(args.receivers)]
    for rx in rxs:
        line(rx)
    time.sleep(0.3)  # past the handshake quiet time
    cpu0, wall0 = cpu_seconds(hub.pid), time.monotonic()
    tx = spawn("tx", args, port)
    tx_result = line(tx)
    cpu1, wall1 = cpu_seconds(hub.pid), time.monotonic()
    rx_results = [line(rx) for rx in rxs]
    assert hub.stdin is not None
    hub.stdin.close()
    hub_result = line(hub)
    for proc in (hub, tx, *rxs):
        proc.wait()
    forwarded = sum(r["frames"] for r in rx_results)
    print(
        json.dumps(
            {
                "config": {k: v for k, v in vars(args).items() if k not in ("role", "port")},
                "offered_frames_per_s": tx_result["sent"] / tx_result["elapsed_s"],
                "forwarded_frames_per_s": forwarded / tx_result["elapsed_s"],
                "lost": tx_result["sent"] * len(rxs) - forwarded,
                "hub_cpu_percent": 100 * (cpu1 - cpu0) / (wall1 - wall0),
                "latency_us": [r["latency_us"] for r in rx_results],
                "receiver_cpu_percent": [100 * r["cpu_s"] / tx_result["elapsed_s"] for r in rx_results],
                "sender_deadline_late_us": tx_result["deadline_late_us"],
                "hub_stats": hub_result["stats"],
                "hub_observed_frames": hub_result["observed"],
            },
            indent=1,
        )
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--role", choices=["run", "hub", "rx", "tx"], default="run")
    p.add_argument("--port", type=int, default=0)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--burst", type=int, default=30)
    p.add_argument("--period", type=float, default=0.005)
    p.add_argument("--receivers", type=int, default=2)
    p.add_argument("--tcp-tune", action="store_true", help="clients set TCP_NODELAY (python-can: tcp_tune)")
    p.add_argument("--local-rx", action="store_true", help="an in-process HubBus in the hub receives all")
    args = p.parse_args()
    {"run": run, "hub": role_hub, "rx": role_rx, "tx": role_tx}[args.role](args)


if __name__ == "__main__":
    main()
