"""The loss study's E9 predictor: the current turns in the body frame against the predicted yaw."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from aquawam_edge import layout as L  # noqa: E402
from export.loss_study import CurrentKinematics  # noqa: E402
from export.models import PredictorConfig  # noqa: E402

S = L.VEHICLE.dim
YAW_RATE = L.StateLayout.angular_rate.stop - 1


def _constant_turn(rate: float, current_xy: tuple[float, float]) -> CurrentKinematics:
    """Both MLPs output a constant offset: each call adds ``rate`` to the yaw rate (every other
    channel stays); the current head outputs ``current_xy`` m/s whatever the token."""
    m = CurrentKinematics(PredictorConfig(state_dim=S, width=8, token_dim=4)).eval()
    with torch.no_grad():
        for mlp in (m.f_nom, m.f_res):
            mlp[8].weight.zero_()
            mlp[8].bias.zero_()
        bias = m.f_nom[8].bias.view(L.K, S)
        bias[:, YAW_RATE] = rate / float(m.delta_std[YAW_RATE])
        m.current_head.bias.copy_(torch.tensor(current_xy) / 0.1)
    return m


def test_the_current_turns_against_the_yaw_over_the_whole_horizon():
    rate, c = 0.3, np.array([0.1, 0.0])
    m = _constant_turn(rate, tuple(c))
    state = torch.zeros(1, S)
    pred = m.imagine(state, torch.zeros(1, L.HISTORY, S + L.COMMAND_DIM), torch.zeros(2, L.H, L.COMMAND_DIM))
    v = pred[0, :, :2].detach().numpy()
    # Every call restarts from the last step, whose yaw rate is ``rate``: its offset adds it again.
    yaw_rates = np.array([rate * (i + 1) for i in range(L.H // L.K) for _ in range(L.K)])
    psi = np.cumsum(yaw_rates) * L.DT_S
    # FRD: a world-fixed vector seen from a hull that turned by ψ is R_z(ψ)ᵀ c.
    turned = np.stack([np.cos(psi) * c[0] + np.sin(psi) * c[1], -np.sin(psi) * c[0] + np.cos(psi) * c[1]], 1)
    np.testing.assert_allclose(v, turned - c, atol=1e-6)
    assert v[-1, 1] < -0.01  # turning to starboard (ψ > 0), a current along +x swings to port: v_y < 0


def test_no_turn_or_no_residual_means_no_term():
    m = _constant_turn(0.0, (0.1, 0.05))
    args = (torch.zeros(1, S), torch.zeros(1, L.HISTORY, S + L.COMMAND_DIM), torch.zeros(3, L.H, L.COMMAND_DIM))
    assert torch.allclose(m.imagine(*args)[..., :2], torch.zeros(3, L.H, 2), atol=1e-7)
    m = _constant_turn(0.3, (0.1, 0.05))
    assert torch.allclose(m.imagine(*args, residual=False)[..., :2], torch.zeros(3, L.H, 2), atol=1e-7)


def test_a_longer_history_variant_is_scored_on_the_same_rows_as_the_16_step_reference():
    from export.dataset import make_windows, synthetic_episodes
    from export.loss_study import same_rows

    es = synthetic_episodes(n=3, steps=120, seed=1)
    long = make_windows(es, history=48)
    short = same_rows(long, L.HISTORY)
    assert np.array_equal(short.rows, long.rows) and len(short) == len(long)
    # the 16-step history is the last 16 steps of the 48-step one; state, actions, future are the same
    np.testing.assert_array_equal(short.history, long.history[:, -L.HISTORY:])
    np.testing.assert_array_equal(short.future, long.future)
    np.testing.assert_array_equal(short.actions, long.actions)
    # every such row is also a row of the 16-step windows, which start earlier in each episode
    assert set(long.rows) < set(make_windows(es).rows)
    with pytest.raises(ValueError, match="48 history steps"):
        same_rows(short, 48)
