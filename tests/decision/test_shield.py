"""The safety shield: hand-made scenes, the simulator as reference, integration, outcomes."""

import pathlib

import numpy as np
import pytest
import torch

from decision_node.baselines import RuleBasedPolicy
from decision_node.evaluation import TEST_SEED_BASE, evaluate_policy
from decision_node.registry import load_policy
from decision_node.train import ReplayBuffer, TrainConfig, td_target, train
from highway_common.path import QuinticPath
from highway_common.scenarios import get_scenario
from highway_common.world import EGO_X, EGO_Y, VEH_X, WorldState
from highway_gym.actions import ActionCodec
from highway_gym.envs import HighwayCore, HighwayVecEnv
from highway_gym.shield import Shield, ShieldParams
from planner_node.quintic import plan_batch

SCENARIO = get_scenario('oncoming')
CODEC = ActionCodec(2, 5)
KEEP = CODEC.keep_action
LANE0 = [int(CODEC.encode(0, d)) for d in range(1, 6)]
LANE1 = [int(CODEC.encode(1, d)) for d in range(1, 6)]
Y0, Y1 = 1.75, 5.25


def scene(cars, ego_v=33.0, ego_y=Y0):
    """One world: the ego at x = 0 keeping its lane, ``cars`` as (x, y, vx) tuples."""
    world = WorldState.empty(1, len(cars))
    world.ego[0] = [0.0, ego_y, ego_v, 0.0, 0.0, 0.0, 5.0, 2.0]
    for i, (x, y, vx) in enumerate(cars):
        world.vehicles[0, i] = [x, y, vx, abs(vx), 5.0, 2.0, 0.0, y]
    world.present[:] = True
    world.target_y_m[:] = ego_y
    return world, QuinticPath.straight(0.0, ego_y)


def shield(**kw):
    return Shield(SCENARIO, shield_params=ShieldParams(**kw))


def test_params_errors_name_the_field():
    for kw, field in [({'horizon_s': 0.0}, 'horizon_s'), ({'time_step_s': -1.0}, 'time_step_s'),
                      ({'lateral_margin_m': float('nan')}, 'lateral_margin_m'),
                      ({'prediction': 'psychic'}, 'prediction'), ({'enabled': 1}, 'enabled'),
                      ({'horizon_s': 2.0, 'commit_s': 3.0}, 'commit_s'),
                      ({'horizon_s': 0.1, 'time_step_s': 0.2}, 'time_step_s')]:
        with pytest.raises(ValueError, match=f'ShieldParams.{field}'):
            ShieldParams(**kw)


@pytest.mark.parametrize('prediction', ['constant_velocity', 'idm'])
def test_an_oncoming_car_in_the_passing_lane_masks_the_lane_change(prediction):
    # A slow car 40 m ahead, an oncoming car 100 m ahead: they meet in about 1.9 s. The 2 and
    # 3 s lane changes would put the ego in its way; the 4 and 5 s ones are still mostly in
    # the own lane when it has passed, and stay allowed.
    world, path = scene([(40.0, Y0, 20.0), (100.0, Y1, -20.0)])
    mask, conflict = shield(prediction=prediction, commit_s=2.0).check(world, path)
    assert not mask[0, LANE1[:3]].any() and (conflict[0, LANE1[1:3]] < 3.0).all()
    assert mask[0, LANE1[3:]].all()
    assert mask[0, KEEP]                    # following the slow car stays safe
    # 200 m ahead, a lane change can still be abandoned within the 2 s commitment; judged
    # over the whole horizon without an escape, every lane change meets the car.
    world, path = scene([(40.0, Y0, 20.0), (200.0, Y1, -20.0)])
    assert shield(prediction=prediction, commit_s=2.0).mask(world, path)[0, LANE1[1:]].all()
    mask = shield(prediction=prediction, commit_s=8.0).mask(world, path)[0]
    assert not mask[LANE1].any() and mask[KEEP]


def test_an_empty_passing_lane_allows_the_lane_change():
    world, path = scene([(40.0, Y0, 20.0), (1400.0, Y1, -20.0)])
    mask, conflict = shield().check(world, path)
    # d = 1 needs ~20 m/s^2 of lateral acceleration: the planner rejects it.
    assert not mask[0, LANE1[0]] and conflict[0, LANE1[0]] == -np.inf
    assert mask[0, LANE1[1:]].all() and mask[0, KEEP]
    # Judged as the keep it turns into, the infeasible target is allowed too.
    assert shield(mask_infeasible=False).mask(world, path)[0, LANE1].all()


def test_a_fast_car_from_behind_in_the_passing_lane_masks_the_lane_change():
    # A slow car close ahead and a faster car (30 m/s) 20 m behind in the passing lane: it
    # would still be beside the ego when the ego arrives in its lane.
    world, path = scene([(30.0, Y0, 20.0), (-20.0, Y1, 30.0)], ego_v=22.0)
    assert not shield().mask(world, path)[0, LANE1[:4]].any()
    assert not shield(commit_s=8.0).mask(world, path)[0, LANE1].any()
    # Far behind, it stays out of reach over the horizon.
    world, path = scene([(30.0, Y0, 20.0), (-400.0, Y1, 30.0)], ego_v=22.0)
    assert shield().mask(world, path)[0, LANE1[1:]].all()


def test_a_lane_change_towards_an_oncoming_car_falls_back_to_the_own_lane():
    # The ego pulled out towards the passing lane 0.75 s ago (a 3 s lane change); an oncoming
    # car 120 m ahead closes at 53 m/s. Keeping the path runs into it; returning does not.
    # (Later in the lane change the planner can no longer reverse it: then keep is all that
    # is feasible, and the fallback.)
    path, ok = plan_batch(-25.0, Y0, 0.0, 0.0, 75.0, Y1, 33.0)
    assert ok[0]
    y, dy, _ = path.evaluate(np.array([0.0]))
    world, _ = scene([(120.0, Y1, -20.0), (-60.0, Y0, 20.0)], ego_y=float(y[0]))
    world.target_y_m[:] = Y1
    assert dy[0] > 0.0
    mask, conflict = shield().check(world, path)
    assert not mask[0, KEEP] and conflict[0, KEEP] < 3.0
    assert not mask[0, LANE1].any()
    assert mask[0, LANE0].any()


def test_every_mask_allows_an_action():
    # Hopeless scenes (in the passing lane, a car alongside in the own lane and an oncoming
    # car just ahead; overlapping already) and the states of rule-driven episodes.
    worlds = [scene([(0.0, Y0, 33.0), (30.0, Y1, -30.0)], ego_y=Y1),
              scene([(3.0, Y0, 10.0), (-3.0, Y0, 40.0)]),
              scene([(20.0, Y1, -30.0)], ego_y=Y1)]
    for world, path in worlds:
        mask, conflict = shield().check(world, path)
        assert mask.any(axis=1).all()
        assert np.isfinite(conflict[mask]).all()        # nothing was safe: the latest wins
    env = HighwayVecEnv(32, 'oncoming')
    env.reset(seed=5)
    rule = RuleBasedPolicy(env.core.scenario, env.core.codec)
    for _ in range(120):
        mask = env.action_mask()
        assert mask.shape == (32, 11) and mask.any(axis=1).all()
        env.step(rule.act(env.core.sim.world()))


def simulated_conflicts(core, params, n_steps):
    """Reference: each action executed by the simulator itself, then kept, over the horizon.

    The same swept overlap test with margins (and the road edges) is applied to the
    simulated states; the first conflict time per action, +inf if none.
    """
    b, n_actions = core.num_envs, core.codec.n_actions
    start = {k: v.copy() for k, v in core.get_state().items()}
    out = np.full((b, n_actions), np.inf)
    dt = core.scenario.dt_s
    for a in range(n_actions):
        core.set_state(start)
        world = core.sim.world()
        for k in range(n_steps):
            ego0, veh0 = world.ego.copy(), world.vehicles.copy()
            core.step(np.full(b, a if k == 0 else core.codec.keep_action))
            ego1, veh1 = world.ego, world.vehicles
            dx0 = veh0[:, :, VEH_X] - ego0[:, None, EGO_X]
            dx1 = veh1[:, :, VEH_X] - ego1[:, None, EGO_X]
            half_l = 5.0 + params.longitudinal_margin_m
            half_w = 2.0 + params.lateral_margin_m
            y_lo = np.minimum(ego0[:, EGO_Y], ego1[:, EGO_Y])[:, None]
            y_hi = np.maximum(ego0[:, EGO_Y], ego1[:, EGO_Y])[:, None]
            car_y = veh0[:, :, 1]
            hit = ((np.minimum(dx0, dx1) < half_l) & (np.maximum(dx0, dx1) > -half_l)
                   & (y_lo < car_y + half_w) & (y_hi > car_y - half_w) & world.present).any(1)
            hit |= (y_lo[:, 0] < 1.0) | (y_hi[:, 0] > core.scenario.road_width_m - 1.0)
            first = hit & np.isinf(out[:, a])
            out[first, a] = (k + 1) * dt
    core.set_state(start)
    return out


def test_the_rollout_is_the_simulators_future():
    # With the simulator's IDM as prediction, its time step and infeasible targets judged as
    # the keep they become, the shield's conflict times are those of the simulator driving
    # each action and then keeping its path.
    params = ShieldParams(horizon_s=4.0, commit_s=4.0, prediction='idm', mask_infeasible=False)
    core = HighwayCore(48, 'oncoming', shield_params=params)
    core.reset(seeds=list(range(100, 148)))
    rule = RuleBasedPolicy(core.scenario, core.codec)
    checked = 0
    for step in range(90):
        if step % 15 == 14:
            _, conflict = core.shield.check(core.sim.world(), core.sim.path)
            reference = simulated_conflicts(core, params, params.n_steps)
            np.testing.assert_array_equal(conflict, reference)
            checked += int(np.isfinite(reference).sum())
        core.step(rule.act(core.sim.world()))
    assert checked > 0                  # some conflicts were found and matched in time


def test_disabled_shield_allows_everything():
    world, path = scene([(40.0, Y0, 20.0), (150.0, Y1, -20.0)])
    assert shield(enabled=False).mask(world, path).all()


def test_filter_replaces_only_masked_actions():
    sh = shield()
    mask = np.ones((3, 11), dtype=bool)
    mask[0, 7] = False
    mask[2, [3, KEEP]] = False
    assert sh.filter([2, 7, 3], mask).tolist() == [2, 7, 0]
    mask[0, :] = False
    mask[0, 4] = True
    q = np.zeros((3, 11))
    q[2, 9] = 1.0
    assert sh.filter([7, 7, 3], mask, q).tolist() == [4, 7, 9]


def test_vector_env_masks_and_final_masks():
    env = HighwayVecEnv(8, 'oncoming', shield_params=ShieldParams())
    env.reset(seed=0)
    assert env.action_mask().shape == (8, 11)
    found = False
    for _ in range(400):
        _, _, terminated, truncated, info = env.step(np.full(8, KEEP))
        if (terminated | truncated).any():
            assert info['final_action_mask'].shape == (8, 11)
            assert info['final_action_mask'].any(axis=1).all()
            found = True
            break
    assert found


def test_the_shield_removes_collisions_of_an_agent_trained_without_it():
    # A real agent that crashes now and then (tests/data/README.md).
    policy, scenario, observation = load_policy(
        pathlib.Path(__file__).parents[1] / 'data' / 'oncoming-full-onestep.safetensors')
    seed_base = TEST_SEED_BASE + 700_000
    plain, _ = evaluate_policy(policy, scenario, observation, 100, seed_base)
    shielded, _ = evaluate_policy(policy, scenario, observation, 100, seed_base,
                                  shield_params=ShieldParams())
    assert plain.collision_pct > 0.0, plain              # the test needs something to remove
    assert shielded.collision_pct < plain.collision_pct, (plain, shielded)
    assert shielded.completion_pct >= plain.completion_pct - 3.0, (plain, shielded)


def test_the_masked_double_dqn_target_picks_among_safe_actions():
    class Fixed(torch.nn.Module):
        def __init__(self, q):
            super().__init__()
            self.q = torch.tensor(q)

        def forward(self, obs):
            return self.q

    online, target = Fixed([[1.0, 5.0, 2.0]]), Fixed([[10.0, 20.0, 30.0]])
    args = (torch.tensor([0.0]), torch.zeros(1, 1), torch.tensor([0.0]), 1.0)
    assert td_target(online, target, *args).item() == 20.0
    masks = torch.tensor([[True, False, True]])
    assert td_target(online, target, *args, next_masks=masks).item() == 30.0
    assert td_target(online, target, *args, double=False,
                     next_masks=torch.tensor([[True, True, False]])).item() == 20.0


def test_replay_buffer_keeps_next_masks_and_loads_old_states():
    buf = ReplayBuffer(4, (2,), n_actions=3)
    masks = np.array([[True, False, True], [False, True, True]])
    buf.add(np.zeros((2, 2)), [0, 1], [0.0, 1.0], np.zeros((2, 2)), [0, 0], masks)
    assert buf.sample(8, np.random.default_rng(0)).next_masks.shape == (8, 3)
    np.testing.assert_array_equal(buf.state()['next_masks'], masks)
    old = ReplayBuffer(4, (2,))
    old.add(np.zeros((2, 2)), [0, 1], [0.0, 1.0], np.zeros((2, 2)), [0, 0])
    buf.load_state(old.state())
    assert buf.next_masks[:2].all()


def test_shielded_training_runs_and_resumes(tmp_path):
    def config(name, total):
        return TrainConfig(scenario='oncoming', observation='limited', num_envs=4,
                           total_steps=total, learning_starts=400, train_every=4,
                           eval_every=1_200, eval_episodes=4, checkpoint_every=1_200,
                           target_update_steps=400, epsilon_steps=1_000, buffer_size=2_000,
                           progress=False, shield=True, out_dir=str(tmp_path / name))

    with pytest.raises(ValueError, match='TrainConfig.shield'):
        TrainConfig(env_id='CartPole-v1', shield=True)
    train(config('whole', 2_400))
    train(config('split', 1_200))
    train(config('split', 2_400))
    with np.load(tmp_path / 'split' / 'checkpoint' / 'buffer.npz') as data:
        assert data['next_masks'].shape == (2_000, 11) and not data['next_masks'].all()
    from decision_node.agent import load_checkpoint

    whole, meta = load_checkpoint(tmp_path / 'whole' / 'final.safetensors')
    split, _ = load_checkpoint(tmp_path / 'split' / 'final.safetensors')
    assert meta['config']['shield'] is True
    for (name, a), (_, b) in zip(whole.state_dict().items(), split.state_dict().items()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)
