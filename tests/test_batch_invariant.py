"""The policy forward of the evaluation: one batched call gives every row exactly what the
one-row call gives it, for every kind of policy file, and stays close to the torch networks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rocketland import evaluation
from rocketland.agents.invariant import BatchInvariantPolicy
from rocketland.agents.networks import Actor, Critic
from rocketland.agents.policy import LoadedPolicy

SIZES = (1, 2, 3, 5, 8, 31, 64, 100, 129)


def _observations(obs_dim: int, n: int = 129) -> np.ndarray:
    # a spread like the env's scaled observations, plus a few large entries the normalisers clip
    obs = np.random.default_rng(1).normal(size=(n, obs_dim)).astype(np.float32)
    obs[::17] *= 50.0
    return obs


def _check(policy) -> None:
    forward = BatchInvariantPolicy(policy)
    obs = _observations(policy.obs_dim)
    full = forward(obs)
    one_row = np.concatenate([forward(obs[i:i + 1]) for i in range(len(obs))])
    np.testing.assert_array_equal(full, one_row)
    for n in SIZES:
        np.testing.assert_array_equal(forward(obs[:n]), one_row[:n])
    # float64 in a fixed order against the float32 torch kernels: rounding apart only
    np.testing.assert_allclose(full, policy(obs), rtol=0, atol=5e-5)


@pytest.mark.parametrize("name", evaluation.SHIPPED_POLICIES)
def test_shipped_policies_give_each_row_its_one_row_action(name):
    _check(evaluation.make_controller(name).policy)


def test_sd3_higher_critic_rule_gives_each_row_its_one_row_action():
    policy = evaluation.make_controller("sd3-dagger").policy
    policy.action_selection = "higher_critic"
    _check(policy)
    obs = _observations(policy.obs_dim)
    a1 = BatchInvariantPolicy(policy).actors[0](obs.astype(np.float64))
    policy.action_selection = "first_actor"
    first = BatchInvariantPolicy(policy).normalized(obs)
    np.testing.assert_array_equal(first, a1)


def _synthetic(algo: str, obs_norm: bool) -> LoadedPolicy:
    torch.manual_seed(3)
    obs_dim, act_dim = 7, 3
    names = ("actor1", "actor2", "critic1", "critic2") if algo == "sd3" else ("actor",)
    tensors = {}
    for name in names:
        net = (Actor if name.startswith("actor") else Critic)(obs_dim, act_dim, [33, 17], obs_norm=obs_norm)
        if obs_norm:
            net.obs_norm.mean.uniform_(-2, 2)
            net.obs_norm.var.uniform_(0.1, 4)
            net.obs_norm.var[2] = 2e-11  # an input that never varied: held at its mean
        tensors.update({f"{name}.{k}": v for k, v in net.state_dict().items()})
    meta = {"algo": algo, "obs_dim": obs_dim, "act_dim": act_dim, "hidden_sizes": [33, 17],
            "actor_hidden_sizes": [33, 17], "action_low": [-2.0, 0.0, -1.0], "action_high": [2.0, 1.0, 3.0],
            "action_selection": "higher_critic"}
    return LoadedPolicy(meta, tensors)


@pytest.mark.parametrize("algo", ["td3", "sd3"])
@pytest.mark.parametrize("obs_norm", [False, True])
def test_normalised_and_scaled_networks_give_each_row_its_one_row_action(algo, obs_norm):
    _check(_synthetic(algo, obs_norm))


def test_a_network_of_another_shape_is_refused():
    policy = _synthetic("td3", False)
    policy.nets["actor"] = torch.nn.Sequential(torch.nn.Linear(7, 3))
    with pytest.raises(TypeError, match="no batch-invariant form"):
        BatchInvariantPolicy(policy)


def test_an_input_that_never_varied_is_held_at_its_mean_and_the_rest_are_standardised():
    """RunningMeanStd after constant values in one input and spread values in the other: a
    deviation in the constant input does not reach the network (the navigation scenario's
    roll-rate noise was amplified 1e4x to +-clip before), the other is (x - mean) / std; the
    batch-invariant forward's normaliser agrees."""
    from rocketland.agents.invariant import _Normaliser
    from rocketland.agents.ppo import RunningMeanStd

    norm = RunningMeanStd(2)
    rng = np.random.default_rng(0)
    for _ in range(20):
        batch = np.stack([np.zeros(1024), rng.normal(3.0, 2.0, 1024)], axis=1)
        norm.update(torch.as_tensor(batch))
    assert norm.var[0] < RunningMeanStd.constant_var < norm.var[1]
    x = torch.tensor([[1e-3, 5.0], [-0.5, 1.0]], dtype=torch.float64)
    out = norm(x)
    np.testing.assert_array_equal(out[:, 0].numpy(), [0.0, 0.0])
    expected = (x[:, 1] - norm.mean[1]) / torch.sqrt(norm.var[1] + norm.epsilon)
    np.testing.assert_allclose(out[:, 1].numpy(), expected.numpy(), rtol=1e-12)
    np.testing.assert_allclose(_Normaliser(norm)(x.numpy()), out.numpy(), rtol=1e-12, atol=0)

