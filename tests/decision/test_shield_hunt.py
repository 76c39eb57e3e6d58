"""bench/shield_hunt.py: drivers that take only the shield's allowed actions, reproducibly."""

import json

import numpy as np
import pytest

from highway_gym.actions import ActionCodec

@pytest.fixture(scope='module')
def hunt(load_bench):
    return load_bench('shield_hunt')


@pytest.mark.parametrize('name', ['uniform', 'changer', 'aggressive', 'oscillate'])
def test_every_driver_picks_an_allowed_action(hunt, name):
    codec = ActionCodec(3, 5)
    rng = np.random.default_rng(0)
    mask = rng.random((64, codec.n_actions)) < 0.3
    mask[:, codec.keep_action] |= ~mask.any(axis=1)          # the shield's rows allow one
    drive = hunt.Driver(name, 1, range(64), codec)
    for _ in range(4):
        actions = drive(mask)
        assert mask[np.arange(64), actions].all()
    if name == 'aggressive':        # the leftmost allowed lane, its shortest distance factor
        lanes, ds, keeps = codec.decode(np.arange(codec.n_actions))
        targets = mask & ~keeps
        lane, d, _ = codec.decode(actions)
        assert np.array_equal(lane, np.where(targets, lanes, -1).max(axis=1))
        for b in np.flatnonzero(targets.any(axis=1)):
            assert d[b] == ds[targets[b] & (lanes == lane[b])].min()


def test_an_episodes_drive_does_not_depend_on_its_batch(hunt, tmp_path):
    together = hunt.drive_episodes('highway', range(3, 9), 'changer', 4)
    alone = hunt.drive_episodes('highway', [5], 'changer', 4)
    assert (together[0][2], together[1][2]) == (alone[0][0], alone[1][0])
    assert (together[0] >= 0).all() and (together[1] > 0).all()
    out = tmp_path / 'rows.json'
    assert hunt.main(['--scenario', 'highway', '--drivers', 'changer', '--draw-seeds', '4',
                      '--episodes', '6', '--first-episode', '3', '--batch', '4',
                      '--json', str(out)]) == 0
    row, = json.loads(out.read_text())
    assert row['episodes'] == 6 and row['collisions'] == 0
    done = int(np.sum(together[0] == hunt.EpisodeStatus.COMPLETED))
    assert row['completion_pct'] == pytest.approx(100.0 * done / 6)


def test_without_the_shield_the_same_drivers_collide(hunt):
    # The control: the hunt sees collisions when there are any. A random driver meets the
    # oncoming cars in their lane; with the shield it pulls out only into gaps.
    status, _ = hunt.drive_episodes('oncoming', range(8), 'uniform', 1, shield=False)
    assert np.isin(status, hunt.BAD).sum() >= 4
    status, _ = hunt.drive_episodes('oncoming', range(8), 'uniform', 1)
    assert not np.isin(status, hunt.BAD).any()


def test_bad_arguments_name_the_option(hunt, capsys, tmp_path):
    trucks = tmp_path / 'trucks.yaml'
    trucks.write_text('vehicle_length_m: [4.0, 16.0]\n')          # not a per-episode field
    for args, field in ((['--episodes', '0'], '--episodes'), (['--batch', '0'], '--batch'),
                        (['--trace', '5', '--episodes', '2'], '--trace'),
                        (['--scenario-config', str(trucks)], 'vehicle_length_m must be a single')):
        with pytest.raises(SystemExit):
            hunt.main(args)
        assert field in capsys.readouterr().err
