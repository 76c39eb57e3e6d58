"""The environment options a policy is trained with: the path's end, the traffic, r3.

Each is a field of its core's parameters (``PlannerParams.end_condition``,
``IDMParams.model``, ``RewardParams.r3_form``) and of the training config (``end_condition``,
``traffic_model``, ``r3_form``), so a checkpoint carries them and every tool that drives a
policy builds the environment it was trained in (:func:`env_options`).
"""

from planner_node.quintic import END_CONDITIONS, PlannerParams
from sim_node.idm import TRAFFIC_MODELS, IDMParams

from .reward import R3_FORMS, RewardParams

__all__ = ['END_CONDITIONS', 'R3_FORMS', 'TRAFFIC_MODELS', 'env_options']


def env_options(config):
    """The planner, traffic and reward parameters a training config (a dict) names.

    Returns ``planner_params``, ``idm_params`` and ``reward_params`` as keyword arguments of
    the environments: the path end condition, the other cars' model and the form of r3 the
    policy was trained with. A config without the fields (an older checkpoint) or ``None``
    gives today's defaults. The reward keeps the default collision penalty (the evaluations
    report the default reward, with the run's r3).
    """
    config = config or {}
    return {'planner_params': PlannerParams(
                end_condition=config.get('end_condition', PlannerParams.end_condition)),
            'idm_params': IDMParams(model=config.get('traffic_model', IDMParams.model)),
            'reward_params': RewardParams(
                r3_form=config.get('r3_form', RewardParams.r3_form))}
