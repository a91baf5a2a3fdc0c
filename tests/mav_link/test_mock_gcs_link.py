"""The mock's GCS link (issue 15): the companion's STATUSTEXT / NAMED_VALUE_FLOAT reach a ground
station on it byte for byte while MAV_1_FORWARD = 1 (its HEARTBEAT too, MAV_HB_FORW_EN = 1, as
genuine PX4 SITL did), nothing addressed to the autopilot alone (PX4's forwarding rule), and nothing
at all with MAV_1_FORWARD = 0."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as m

from mav_link.mock.px4_behaviour import MockConfig, MockWorld
from mav_link.mock.server import MockServer
from mav_link.mock.vehicle import Disturbances


class _Collector(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.parser = m.MAVLink(None)
        self.parser.robust_parsing = True
        self.msgs: list[Any] = []
        self.raw: list[bytes] = []

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.raw.append(data)
        self.msgs += [x for x in (self.parser.parse_buffer(data) or []) if x.get_type() != "BAD_DATA"]


def _companion(msg: Any) -> bytes:
    tx = m.MAVLink(None, srcSystem=1, srcComponent=191)
    buf: bytes = msg.pack(tx)
    return buf


async def _run(forward: int, hb_forward: int = 1) -> tuple[_Collector, bytes, bytes]:
    loop = asyncio.get_running_loop()
    svc_t, _svc = await loop.create_datagram_endpoint(_Collector, local_addr=("127.0.0.1", 0))
    gcs_t, gcs = await loop.create_datagram_endpoint(_Collector, local_addr=("127.0.0.1", 0))
    world = MockWorld(MockConfig(disturbances=Disturbances.none(), start_on_ground=True))
    world.params._values["MAV_1_FORWARD"] = float(forward)
    world.params._values["MAV_HB_FORW_EN"] = float(hb_forward)
    server = MockServer(
        world,
        ("127.0.0.1", 0),
        svc_t.get_extra_info("sockname")[:2],
        duration_s=1.5,
        log=lambda s: None,
        gcs_bind=("127.0.0.1", 0),
        gcs_target=gcs_t.get_extra_info("sockname")[:2],
    )
    task = asyncio.create_task(server.run())
    text = _companion(m.MAVLink_statustext_message(2, b"avc: ABORT carrier lost 0.6s -> HOLD", 0, 0))
    value = _companion(m.MAVLink_named_value_float_message(1234, b"avc_dpad", 2.5))
    try:
        await asyncio.wait_for(server.ready.wait(), 5.0)
        await asyncio.sleep(0.3)
        for buf in (
            text,
            value,
            _companion(m.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)),
            _companion(m.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5)),
        ):
            svc_t.sendto(buf, server.bound)
        await asyncio.wait_for(task, 10.0)
    finally:
        if not task.done():
            server.stop()
            await task
        svc_t.close()
        gcs_t.close()
    return gcs, text, value


@pytest.mark.asyncio
async def test_companion_messages_are_forwarded_to_the_gcs_link() -> None:
    gcs, text, value = await _run(forward=1)
    from_companion = [x for x in gcs.msgs if x.get_srcComponent() == 191]
    assert [x.get_type() for x in from_companion] == ["STATUSTEXT", "NAMED_VALUE_FLOAT", "HEARTBEAT"]
    assert (
        from_companion[0].text == "avc: ABORT carrier lost 0.6s -> HOLD" and from_companion[0].severity == 2
    )
    assert text in gcs.raw and value in gcs.raw  # byte for byte, as PX4 passes them on
    # the vehicle itself is visible there (HEARTBEAT from the autopilot), not its full telemetry
    types = {x.get_type() for x in gcs.msgs if x.get_srcComponent() == 1}
    assert "HEARTBEAT" in types and "ATTITUDE" not in types


@pytest.mark.asyncio
async def test_companion_heartbeat_not_forwarded_with_mav_hb_forw_en_off() -> None:
    gcs, _, _ = await _run(forward=1, hb_forward=0)
    types = [x.get_type() for x in gcs.msgs if x.get_srcComponent() == 191]
    assert types == ["STATUSTEXT", "NAMED_VALUE_FLOAT"]


@pytest.mark.asyncio
async def test_nothing_is_forwarded_with_forwarding_off() -> None:
    gcs, _, _ = await _run(forward=0)
    assert [x for x in gcs.msgs if x.get_srcComponent() == 191] == []
    assert any(x.get_type() == "HEARTBEAT" for x in gcs.msgs)  # the link itself works
