"""Cross-check: the project's own codec (mav_link.codec.Decoder) reads the mock's bytes back to
the mock's true states. Catches frame/convention disagreements between the two sides early."""

from __future__ import annotations

import numpy as np
import pytest

from mav_link.codec import Decoder, DecoderConfig, Encoder
from mav_link.mock.px4_behaviour import MockConfig, MockWorld
from mav_link.mock.vehicle import Disturbances
from mav_link.states import FrameSource
from planning.carrier import CircleCarrier
from planning.model import QuadrotorParams

P = QuadrotorParams()


def _fly(offset: tuple[float, float, float]) -> tuple[MockWorld, Decoder]:
    x0 = P.hover_state([-1.0, 2.0, 3.0])
    x0[3:6] = [0.4, -0.3, 0.2]
    w = MockWorld(
        MockConfig(
            disturbances=Disturbances.none(),
            start_state=x0,
            carrier=CircleCarrier((1.0, 0.0, 2.5), 1.0, 1.0, 0.0),
            carrier_origin_offset_enu_m=np.array(offset),
        )
    )
    dec = Decoder(DecoderConfig(vehicle_system_id=1, carrier_system_id=2))
    encs = {s: Encoder(s, 1) for s in (1, 2)}
    t = 0.0
    while t < 2.0 - 1e-9:
        t += 0.002
        for o in w.advance(t):
            dec.feed_datagram(encs[o.src_system].pack(o.msg), t)
    return w, dec


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (4.0, -3.0, 0.5)])
def test_codec_reads_the_mock_back_to_its_true_states(offset: tuple[float, float, float]) -> None:
    w, dec = _fly(offset)
    v = dec.vehicle
    assert v is not None and v.has_kinematics
    x = w.vehicle.true_state  # the last physics step emitted every stream (t = 2.0 s)
    assert v.pos_enu_m is not None and v.vel_enu_mps is not None
    assert v.q_enu_flu_wxyz is not None and v.rates_flu_radps is not None
    assert np.allclose(v.pos_enu_m, x[0:3], atol=1e-5)
    assert np.allclose(v.vel_enu_mps, x[3:6], atol=1e-5)
    q = v.q_enu_flu_wxyz * np.sign(v.q_enu_flu_wxyz[0] * x[6] + 1e-300)
    assert np.allclose(q, x[6:10] * np.sign(x[6]), atol=1e-5)
    assert np.allclose(v.rates_flu_radps, x[10:13], atol=1e-5)
    assert v.armed and v.mode is not None and v.mode.name == "AUTO.LOITER"
    c = dec.carrier
    assert c is not None
    cx = w.carrier.state(w.t_s)
    shared = offset == (0.0, 0.0, 0.0)
    # through the shared local origin exactly; through GLOBAL_POSITION_INT within its 1e-7 deg / mm
    assert np.allclose(c.pos_enu_m, cx[0:3], atol=1e-5 if shared else 0.02)
    assert np.allclose(c.vel_enu_mps, cx[3:6], atol=1e-5 if shared else 0.02)
    assert c.frame_source is (FrameSource.LOCAL_NED if shared else FrameSource.GLOBAL_VIA_ORIGIN)
    assert dec.counters.bad_crc == 0 and dec.counters.bad_data == 0
