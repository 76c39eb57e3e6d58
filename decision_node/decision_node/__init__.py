"""The DQN decision maker: network and checkpoints, learner, evaluator, policies, node.

The environment it learns in (observations, reward, actions, shield, Gymnasium envs) is the
package ``highway_gym``.
"""
