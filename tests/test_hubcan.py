"""The bus spec's socketcand options and the ``youbot_hub`` interface's batch send, through a real hub."""

from __future__ import annotations

import can
import pytest

from firmware_sim.bus.hub import SocketcandHub
from youbot_hil.infra.canbus import BusSpec, open_bus, parse_bus_spec, send_batch
from youbot_hil.infra.hubcan import HubBus

LIVENESS_S = 20.0


def test_socketcand_spec_options_round_trip() -> None:
    assert parse_bus_spec("socketcand://127.0.0.1:29536") == BusSpec("socketcand", host="127.0.0.1", port=29536)
    for spec in ("socketcand://h:1?client=python-can", "socketcand://h:1?nodelay=0", "socketcand://h:1"):
        assert str(parse_bus_spec(spec)) == spec
    s = parse_bus_spec("socketcand://h:1?client=python-can&nodelay=0")
    assert (s.client, s.nodelay) == ("python-can", False)
    for bad in ("socketcand://h:1?client=other", "socketcand://h:1?nodelay=2", "socketcand://h:1?x=1"):
        with pytest.raises(ValueError):
            parse_bus_spec(bad)


def test_open_bus_picks_the_interface_and_send_batch_keeps_the_order() -> None:
    with SocketcandHub(port=0, handshake_quiet_s=0.0) as hub:
        order: list[int] = []
        hub.add_observer(lambda m: order.append(m.arbitration_id))
        ours = open_bus(f"socketcand://127.0.0.1:{hub.port}")
        theirs = open_bus(f"socketcand://127.0.0.1:{hub.port}?client=python-can")
        try:
            assert isinstance(ours, HubBus)
            assert not isinstance(theirs, HubBus)
            msgs = [can.Message(arbitration_id=0x200 + i, data=bytes([i] * i), is_extended_id=False) for i in range(9)]
            msgs.append(can.Message(arbitration_id=0x1234567, data=b"\xff", is_extended_id=True))
            for sender, receiver in ((ours, theirs), (theirs, ours)):
                send_batch(sender, msgs)  # python-can's client: one by one
                got = [receiver.recv(timeout=LIVENESS_S) for _ in msgs]
                assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got if m is not None] == [
                    (m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in msgs
                ]
            assert order == [m.arbitration_id for m in msgs] * 2
            assert ours.bad_lines == 0
        finally:
            ours.shutdown()
            theirs.shutdown()


def test_a_closed_hub_is_a_can_error() -> None:
    hub = SocketcandHub(port=0, handshake_quiet_s=0.0)
    hub.start()
    bus = open_bus(f"socketcand://127.0.0.1:{hub.port}")
    try:
        hub.stop()
        with pytest.raises(can.CanOperationError) as err:
            bus.recv(timeout=LIVENESS_S)
        assert isinstance(err.value.__cause__, ConnectionResetError)  # classify(): "hub lost"
    finally:
        bus.shutdown()
