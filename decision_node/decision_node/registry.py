"""The shipped policies: where they live, which is best for a scenario, how to load one.

A shipped policy is ``policies/<name>.safetensors`` (the network and its training config)
with a ``<name>.json`` sidecar (the documented test figures). The node, the evaluator, the
demo and the report all find and load policies here, by shipped name or by checkpoint path.
"""

import json
import pathlib

from .agent import CheckpointError, Policy
from .evaluation import selection_key
from .trained_with import POLICY_DIR


def shipped_policies():
    """Names of the shipped policies."""
    return sorted(p.stem for p in POLICY_DIR.glob('*.safetensors'))


def best_shipped(scenario, shield=False):
    """Name of the shipped policy of ``scenario`` with the best documented test figures.

    ``shield=False``: among the policies trained and tested without the shield (the paper's
    agents). ``shield=True``: among the shield-trained ones (``"shield": true`` in the
    sidecar, ``<name>-shielded``), documented with shielded test figures, for driving with
    the shield on; where there is none, as ``shield=False``. A scenario with no policy of its
    own (``highway``) gets the ``mixed`` generalist of the same kind (shielded or not).
    """
    best, best_key, own = None, None, False
    for name in shipped_policies():
        sidecar = json.loads((POLICY_DIR / f'{name}.json').read_text())
        if sidecar.get('scenario') != scenario:
            continue
        own = True
        if bool(sidecar.get('shield')) != shield:
            continue
        key = selection_key(sidecar['test'])
        if best_key is None or key > best_key:
            best, best_key = name, key
    if best is None and not own and scenario != 'mixed':
        return best_shipped('mixed', shield)
    if best is None and shield:
        return best_shipped(scenario)
    return best


def resolve_policy(name_or_path):
    """Path of a shipped policy name or of a checkpoint file."""
    path = pathlib.Path(name_or_path)
    if path.suffix == '.safetensors' or path.exists():
        return path
    candidate = POLICY_DIR / f'{name_or_path}.safetensors'
    if candidate.exists():
        return candidate
    raise CheckpointError(f'{name_or_path!r} is neither a checkpoint file nor a shipped policy '
                          f'(shipped: {", ".join(shipped_policies()) or "none"})')


def load_policy(name_or_path):
    """Load a :class:`Policy` by shipped name or path; returns (policy, scenario, observation)."""
    policy = Policy.load(resolve_policy(name_or_path))
    config = policy.metadata.get('config', {})
    return policy, config.get('scenario'), config.get('observation')
