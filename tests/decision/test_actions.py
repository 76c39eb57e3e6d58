"""The action codec (paper eqs. 5-7)."""

import numpy as np
import pytest

from highway_gym.actions import ActionCodec


def test_every_action_decodes_as_documented():
    codec = ActionCodec(n_lanes=2, d_max=5)
    assert codec.n_actions == 11            # eq. 5: L_max * D_max + 1
    assert codec.keep_action == 10
    expected = {a: (a // 5, a % 5 + 1) for a in range(10)}
    for a, (lane, d) in expected.items():
        got_lane, got_d, keep = codec.decode(a)
        assert (int(got_lane), int(got_d), bool(keep)) == (lane, d, False), a
        assert int(codec.encode(lane, d)) == a
    lane, d, keep = codec.decode(10)
    assert bool(keep) and int(lane) == -1 and int(d) == 0


def test_lane_is_integer_division_not_rounding():
    # eq. 6 prints round(a / D_max): a = 3 would land in lane 1 with d = 4. Lanes are a // D.
    codec = ActionCodec(n_lanes=3, d_max=5)
    lanes, ds, _ = codec.decode(np.arange(15))
    np.testing.assert_array_equal(lanes, np.repeat([0, 1, 2], 5))
    np.testing.assert_array_equal(ds, np.tile([1, 2, 3, 4, 5], 3))


def test_target_points():
    codec = ActionCodec(n_lanes=2, d_max=5)
    x_t, y_t, keep = codec.target(np.array([0, 7, 10]), 100.0, 30.0, 3.5)
    np.testing.assert_allclose(x_t[:2], [100.0 + 30.0 * 1, 100.0 + 30.0 * 3])
    np.testing.assert_allclose(y_t[:2], [1.75, 5.25])        # (lane + 1/2) * w
    assert np.isnan(x_t[2]) and np.isnan(y_t[2])
    np.testing.assert_array_equal(keep, [False, False, True])


@pytest.mark.parametrize('action', [-1, 11, 2.5])
def test_bad_actions_are_rejected(action):
    with pytest.raises(ValueError, match='actions'):
        ActionCodec(2, 5).decode(action)


def test_bad_codec_parameters_name_the_field():
    with pytest.raises(ValueError, match='d_max'):
        ActionCodec(2, 0)
    with pytest.raises(ValueError, match='n_lanes'):
        ActionCodec(1.5, 5)
