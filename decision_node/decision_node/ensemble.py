"""Q-ensembles: several Q-networks of one observation in one checkpoint, acting on their mean.

An ensemble checkpoint is an ordinary checkpoint (:func:`decision_node.agent.save_checkpoint`)
whose network (tensors ``q.*``) is the first member; members 2 .. K are stored as
``ensemble.<k>.q.*`` with their specs in the ``ensemble`` metadata entry. A policy loaded
from it (:meth:`decision_node.agent.Policy.load`) takes the mean of the members' Q-values per
action, so every consumer (evaluator, node, demo, shield) drives it as one policy. Members
must read the same observation (input shape, action count and observation fields of their
training configs) and be driven in the same environment (path end condition, traffic model,
r3 form), so the mean compares like with like; their widths and depths may differ.

``highway-ensemble OUT IN [IN ...]`` writes one from checkpoints (see :func:`main`); with
``--test`` it tests it as the generalists are tested, with ``--ship NAME`` ships it
(:mod:`decision_node.ensemble_ship`).
"""

import argparse
import hashlib
import pathlib
import sys

from .agent import CheckpointError, NetworkSpec, Policy, network_from, read_checkpoint
from .evaluate import apply_threads

PREFIX = 'ensemble.'
COMBINE = 'mean'


def _observation_fields(metadata):
    """What a member's environment is built from: its observation fields and env options.

    The fields are those a consumer builds
    (:func:`~decision_node.evaluation.observation_params_for`), so a field that a member's
    config lacks (written before the field existed) reads as the default it was trained with.
    """
    from highway_gym.observations import POLICY_FIELDS
    from highway_gym.options import env_options
    from .evaluation import observation_params_for
    config = metadata.get('config') or {}
    kind = config.get('observation')
    params = observation_params_for(config, kind or 'full', metadata.get('network'))
    fields = {f: getattr(params, f) for f in POLICY_FIELDS if f != 'kind'}
    fields['observation'] = kind
    options = env_options(config)
    fields.update(end_condition=options['planner_params'].end_condition,
                  traffic_model=options['idm_params'].model,
                  r3_form=options['reward_params'].r3_form)
    return fields


def check_members(members):
    """Raise :class:`CheckpointError` unless ``members`` ((path, metadata), ...) can be averaged.

    At least two; the same input shape and action count; the same observation fields and
    env options (path end, traffic model, r3 form) in their training configs, since the
    ensemble's environment is built from the first one's; none an ensemble or with a safety
    head already.
    """
    if len(members) < 2:
        raise CheckpointError(f'an ensemble needs at least 2 members, got {len(members)}')
    (first_path, first), *rest = members
    for path, metadata in members:
        for key in ('ensemble', 'safety_head'):
            if key in metadata:
                raise CheckpointError(f'{path}: has {key!r}; members must be plain Q-networks')
    for path, metadata in rest:
        a, b = first['network'], metadata['network']
        if (tuple(a.obs_shape), a.n_actions) != (tuple(b.obs_shape), b.n_actions):
            raise CheckpointError(
                f'{path}: network input {tuple(b.obs_shape)} x {b.n_actions} actions differs '
                f'from {first_path}: {tuple(a.obs_shape)} x {a.n_actions}')
        fa, fb = _observation_fields(first), _observation_fields(metadata)
        diff = sorted(k for k in fa if fa[k] != fb[k])
        if diff:
            raise CheckpointError(f'{path}: observation field {diff[0]!r} is {fb[diff[0]]!r}, '
                                  f'{first_path} has {fa[diff[0]]!r}')


def write_ensemble(out, paths, note=None):
    """Write the ensemble of the checkpoints ``paths`` to ``out``; return its metadata entry.

    The first checkpoint's metadata (training config and the rest) is the ensemble's; the
    ``ensemble`` entry lists each member's source file name and SHA-256.
    """
    from .agent import save_checkpoint
    read, digests = [], []
    for p in map(pathlib.Path, paths):
        data = p.read_bytes() if p.is_file() else None   # read once: the digest is of
        read.append((p, read_checkpoint(p, data)))        # the weights loaded (None: raises)
        digests.append(hashlib.sha256(data).hexdigest())
    check_members([(p, meta) for p, (_, meta) in read])
    networks = [network_from(t, meta, p) for p, (t, meta) in read]
    extra = {}
    for k, net in enumerate(networks[1:], start=2):
        for name, value in net.state_dict().items():
            extra[f'{PREFIX}{k}.q.{name}'] = value
    entry = {'members': len(networks), 'combine': COMBINE,
             'networks': [n.spec.to_json() for n in networks[1:]],
             'sources': [{'file': p.name, 'sha256': d} for (p, _), d in zip(read, digests)]}
    if note:
        entry['note'] = note
    metadata = {k: v for k, v in read[0][1][1].items() if k != 'network'}
    metadata['ensemble'] = entry
    save_checkpoint(out, networks[0], metadata, extra)
    return entry


def member_policies(tensors, entry, path):
    """The members 2 .. K of an ensemble checkpoint, as :class:`Policy` objects."""
    if not isinstance(entry, dict) or entry.get('combine') != COMBINE:
        raise CheckpointError(f'{path}: ensemble entry is not a {COMBINE!r} ensemble')
    specs = entry.get('networks')
    if not isinstance(specs, list) or entry.get('members') != len(specs) + 1 or not specs:
        raise CheckpointError(f'{path}: ensemble entry lists {entry.get("members")!r} members '
                              f'but {len(specs) if isinstance(specs, list) else 0} extra specs')
    members = []
    for k, spec_json in enumerate(specs, start=2):
        prefix = f'{PREFIX}{k}.'
        try:
            spec = NetworkSpec.from_json(spec_json)
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f'{path}: ensemble member {k}: bad network spec ({exc})') \
                from None
        member = {t[len(prefix):]: v for t, v in tensors.items() if t.startswith(prefix)}
        members.append(Policy(network_from(member, {'network': spec}, f'{path} member {k}')))
    return members


class MeanQ:
    """Mean of the Q-values of policies on one observation batch."""

    def __init__(self, policies):
        self.policies = list(policies)

    def __call__(self, x):
        total = self.policies[0].q_values(x)
        for p in self.policies[1:]:
            total = total + p.q_values(x)
        return total / len(self.policies)


def ensemble_q_function(network, metadata, tensors, path):
    """The ``q_function`` of an ensemble checkpoint: the mean over its members."""
    first = Policy(network, metadata)
    members = member_policies(tensors, metadata['ensemble'], path)
    for k, m in enumerate(members, start=2):
        if (m.spec.obs_shape, m.spec.n_actions) != (first.spec.obs_shape, first.spec.n_actions):
            raise CheckpointError(f'{path}: ensemble member {k} does not read the first '
                                  f"member's input")
    return MeanQ([first] + members)


def main(argv=None):
    """``highway-ensemble``: write a Q-ensemble checkpoint from trained checkpoints."""
    from . import ensemble_ship
    parser = argparse.ArgumentParser(
        prog='highway-ensemble', description=__doc__.split('\n\n')[0],
        epilog="The ensemble acts greedily on the mean of its members' Q-values; load it as "
               "any checkpoint (highway-evaluate OUT, the dqn_policy node's policy "
               'parameter).')
    parser.add_argument('out', help='checkpoint file to write (.safetensors)')
    parser.add_argument('members', nargs='+', help='member checkpoints (at least 2), the '
                        'first one giving the training config')
    parser.add_argument('--note', help='free text stored with the ensemble entry')
    ensemble_ship.add_arguments(parser)
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.paper_episodes < 1:
        parser.error('--episodes and --paper-episodes must be at least 1')
    apply_threads(parser, args)
    try:
        entry = write_ensemble(args.out, args.members, args.note)
        print(f'highway-ensemble: {entry["members"]} members -> {args.out}')
        return ensemble_ship.run(args)
    except (CheckpointError, ValueError) as exc:
        print(f'highway-ensemble: {exc}', file=sys.stderr)
        return 2
