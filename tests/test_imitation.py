"""Learning from the guidance baseline (rocketland.imitation): DAgger phase, cloning term,
config errors, exact resume with a teacher."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from rocketland.agents.buffer import ReplayBuffer
from rocketland.agents.core import make_agent
from rocketland.config import config_from_dict
from rocketland.imitation import fit_actors, flight_seeds, pretrain
from rocketland.training import Trainer
from test_training import assert_same_weights, curve, final_weights


def rocket_config(total_steps: int = 96, algo: str = "sd3", **imitation):
    """The rocket with a teacher, everything tiny: one teacher landing, one DAgger round of
    one landing, a few fit steps; 4 envs, checkpoint at 48 steps."""
    values = {"teacher": "gfold", "teacher_episodes": 1, "dagger_rounds": 1,
              "dagger_episodes": 1, "fit_steps": 20, "workers": 1,
              "critic_warmup_updates": 3}
    values.update(imitation)
    return config_from_dict({
        "agent": {"algo": algo, "hidden_sizes": [16, 16], "num_noise_samples": 2,
                  "batch_size": 16, "learning_starts": 0, "updates_per_step": 0.25,
                  "buffer_size": 5000},
        "run": {"total_steps": total_steps, "num_envs": 4, "eval_every": 0, "eval_episodes": 1,
                "checkpoint_every": 48, "log_every": 8, "num_threads": 1, "device": "cpu",
                "seed": 3},
        "imitation": values,
        "env_kwargs": {"observation": "extended"}})


def test_config_errors_name_the_imitation_field():
    with pytest.raises(ValueError, match="imitation.teacher"):
        config_from_dict({"imitation": {"teacher": "oracle"}})
    with pytest.raises(ValueError, match="imitation.bc_weight"):
        config_from_dict({"imitation": {"bc_weight": -1.0}})
    with pytest.raises(ValueError, match="imitation.tutor: unknown key"):
        config_from_dict({"imitation": {"tutor": "gfold"}})
    assert not config_from_dict({}).imitation.enabled  # pure RL unless asked


def test_teacher_needs_the_rocket_env(tmp_path):
    cfg = config_from_dict({"preset": "sb3", "run": {"env_id": "Pendulum-v1", "num_threads": 1},
                            "imitation": {"teacher": "gfold"}}, "td3")
    with pytest.raises(ValueError, match="imitation.teacher.*Pendulum"):
        Trainer(cfg, tmp_path / "p", progress=False, tensorboard=False)


@pytest.mark.parametrize("algo", ["td3", "sd3"])
def test_cloning_term_pulls_the_actor_to_the_teacher_and_warmup_freezes_it(algo):
    cfg = config_from_dict({"agent": {"hidden_sizes": [16, 16],
                                      "num_noise_samples": 2, "actor_lr": 3e-3,
                                      "policy_delay": 1}}, algo)
    agent = make_agent(4, 2, cfg.agent, seed=0)
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(4, 2, 1000)
    buffer.add(rng.normal(size=(256, 4)), rng.uniform(-1, 1, (256, 2)), rng.normal(size=256),
               rng.normal(size=(256, 4)), np.zeros(256))
    teacher_obs = rng.normal(size=(64, 4)).astype(np.float32)
    teacher_actions = np.tile(np.array([[0.6, -0.4]], np.float32), (64, 1))

    def cloning_error():
        with torch.no_grad():
            return float(((agent.actors[0](torch.as_tensor(teacher_obs))
                           - torch.as_tensor(teacher_actions)) ** 2).mean())

    before = [p.clone() for p in agent.actors[0].parameters()]
    agent.update(buffer.sample(64, rng), update_actor=False)
    for p, q in zip(before, agent.actors[0].parameters(), strict=True):
        assert torch.equal(p, q)  # critics alone
    start = cloning_error()
    teacher = {"obs": teacher_obs, "actions": teacher_actions, "weight": 100.0}
    for _ in range(150):
        agent.update(buffer.sample(64, rng), cloning=teacher)
    assert cloning_error() < 0.2 * start


def test_fit_actors_reaches_a_linear_teacher():
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(2000, 5)).astype(np.float32)
    actions = np.tanh(obs @ rng.normal(size=(5, 2)) * 0.5).astype(np.float32)
    cfg = config_from_dict({"agent": {"hidden_sizes": [32, 32]}}, "sd3")
    agent = make_agent(5, 2, cfg.agent, seed=0)
    baseline = float(np.mean(actions ** 2))
    loss = fit_actors(agent.actors, obs, actions, 1500, 3e-3, 128, torch.Generator().manual_seed(0))
    assert loss < 0.05 * baseline
    for actor in agent.actors:  # both SD3 actors are fitted
        with torch.no_grad():
            err = float(((actor(torch.as_tensor(obs)) - torch.as_tensor(actions)) ** 2).mean())
        assert err < 0.05 * baseline


def test_cosine_fit_ends_closer_than_a_constant_step():
    """Same draws and steps on noisy labels: decaying the step size to 0 averages the label
    noise out, holding a large one keeps chasing it (error measured against the clean
    teacher; equal errors would mean the schedule was not applied)."""
    rng = np.random.default_rng(2)
    obs = rng.normal(size=(4000, 5)).astype(np.float32)
    clean = np.tanh(np.sin(obs @ rng.normal(size=(5, 2)))).astype(np.float32)
    actions = clean + rng.normal(scale=0.3, size=clean.shape).astype(np.float32)
    cfg = config_from_dict({"agent": {"hidden_sizes": [32, 32]}}, "sd3")
    errors = {}
    for schedule in ("constant", "cosine"):
        agent = make_agent(5, 2, cfg.agent, seed=0)
        fit_actors(agent.actors[:1], obs, actions, 1500, 1e-2, 128,
                   torch.Generator().manual_seed(0), schedule)
        with torch.no_grad():
            errors[schedule] = float(((agent.actors[0](torch.as_tensor(obs))
                                       - torch.as_tensor(clean)) ** 2).mean())
    assert errors["cosine"] < errors["constant"], errors


def test_flight_seeds_are_disjoint_across_rounds_and_from_evaluation():
    seeds = [s for k in range(5) for s in flight_seeds(0, k, 200)]
    assert len(set(seeds)) == len(seeds)
    assert min(seeds) > 1_000_000 + 100_000  # evaluation uses 1e6 + i


def test_pretrain_labels_every_flown_state_and_syncs_targets():
    cfg = rocket_config()
    agent = make_agent(24, 3, cfg.agent, seed=0)
    buffer = ReplayBuffer(24, 3, 5000)
    labels, record = pretrain(agent, cfg, buffer, progress=False)
    assert len(buffer) == record["env_steps"] == len(labels["obs"]) == record["labels"]
    assert [r["flown_by"] for r in record["rounds"]] == ["teacher", "learner"]
    assert record["rounds"][0]["success_rate"] == 1.0  # the teacher lands (docs/guidance.md)
    # round 0 stored the teacher's own actions: executed action == label there
    n0 = record["rounds"][0]["labels"]
    np.testing.assert_array_equal(buffer.actions[:n0], labels["actions"][:n0])
    assert np.all(np.abs(labels["actions"]) <= 1.0)
    for actor, target in zip(agent.actors, agent.actor_targets, strict=True):
        for p, q in zip(actor.parameters(), target.parameters(), strict=True):
            assert torch.equal(p, q)


def test_selection_hands_rl_the_refit_that_validated_best(monkeypatch):
    """select_episodes: every refit is flown on the validation starts and the best one (ties:
    the later) is what the phase leaves in the actors. The validation readings are scripted
    here so the best round is known; the weights left must be that round's refit, not the
    last one."""
    import rocketland.imitation as imitation

    readings, snapshots = iter([0.5, 0.75, 0.25, 0.75, 0.0]), []

    def scripted(agent, env, scaler):
        assert env.num_envs == 2  # one validation landing per sub-env
        snapshots.append([p.detach().clone() for p in agent.actors[0].parameters()])
        return next(readings)

    monkeypatch.setattr(imitation, "validation_success", scripted)
    cfg = rocket_config(dagger_rounds=4, select_episodes=2, fit_steps=5)
    agent = make_agent(24, 3, cfg.agent, seed=0)
    _, record = pretrain(agent, cfg, ReplayBuffer(24, 3, 20000), progress=False)
    assert record["selected_round"] == 3  # 0.75 in rounds 1 and 3: the later
    assert [r["validation_success_rate"] for r in record["rounds"]] == [0.5, 0.75, 0.25, 0.75, 0.0]
    assert not all(torch.equal(p, q) for p, q in zip(snapshots[3], snapshots[4], strict=True))
    for p, q in zip(agent.actors[0].parameters(), snapshots[3], strict=True):
        assert torch.equal(p, q)
    for p, q in zip(agent.actors[0].parameters(), agent.actor_targets[0].parameters(), strict=True):
        assert torch.equal(p, q)


def test_validation_flies_deterministic_landings_from_their_own_seeds():
    from rocketland.imitation import VALIDATION_SEED, validation_success
    from rocketland.rollout import ActionScaler, evaluation_env_kwargs, make_vector_env

    lowest_flight_seed = min(s for k in range(1000) for s in flight_seeds(999, k, 1000))
    assert VALIDATION_SEED + 100_000 < lowest_flight_seed
    assert VALIDATION_SEED > 1_000_000 + 100_000  # periodic evaluation: 1e6 + i
    cfg = rocket_config()
    agent = make_agent(24, 3, cfg.agent, seed=0)
    env = make_vector_env(cfg.run.env_id, 3, evaluation_env_kwargs(cfg.env_kwargs))
    scaler = ActionScaler(env.single_action_space)
    first, second = validation_success(agent, env, scaler), validation_success(agent, env, scaler)
    env.close()
    assert first == second == 0.0  # an untrained actor does not land; same starts twice


@pytest.mark.parametrize("algo", ["sd3", "td3"])  # td3: the hand-written update (bf16 on AMX)
def test_run_with_teacher_resumes_exactly_and_records_the_phase(tmp_path, algo):
    full, cut = tmp_path / "full", tmp_path / "cut"
    Trainer(rocket_config(algo=algo), full, progress=False, tensorboard=False).train()
    Trainer(rocket_config(algo=algo), cut, progress=False, tensorboard=False).train(_stop_after=72)
    Trainer.resume(cut, progress=False, tensorboard=False).train()
    assert curve(cut) == curve(full)
    assert any(r["tag"] == "losses/actor_loss" for r in curve(full))  # past the warm-up
    assert_same_weights(final_weights(cut), final_weights(full))
    training = json.loads((full / "policy.json").read_text())["training"]
    assert training["imitation"]["teacher"] == "gfold"
    assert training["imitation"]["episodes"] == 2
    assert "eval/success_rate" in training["imitation"]["eval"]


def test_teacher_touchdown_speed_reaches_the_teacher():
    """The teacher's landing ends at about the vertical speed it is told to aim for."""
    from rocketland.envs.task import FINE_VELOCITY_SCALE
    from rocketland.imitation import fly_labelled

    speeds = {}
    for aim in (0.5, 1.0):
        flight = fly_labelled("rocketland/RocketLanding-v0", {"observation": "extended"}, 11,
                              None, (16, 16), {"touchdown_speed": aim})
        assert flight["success"]
        assert flight["terminated"][-1] == 1.0 and not flight["terminated"][:-1].any()
        speeds[aim] = -float(flight["next_obs"][-1, 22]) * FINE_VELOCITY_SCALE[1]
    assert abs(speeds[0.5] - 0.5) < 0.25 and abs(speeds[1.0] - 1.0) < 0.25, speeds


def test_teacher_thrust_reserve_reaches_the_teacher():
    """A teacher planning with less of Tmax brakes earlier: slower at 400 m and at 200 m on
    the same start, and still lands (the setting must reach its planner: equal speeds fail)."""
    from rocketland.envs.task import POSITION_SCALE, VELOCITY_SCALE
    from rocketland.imitation import fly_labelled

    speeds = {}
    for reserve in (0.05, 0.15):
        flight = fly_labelled("rocketland/RocketLanding-v0", {"observation": "extended"}, 11,
                              None, (16, 16), {"thrust_reserve": reserve})
        assert flight["success"]
        altitude = flight["obs"][:, 1] * POSITION_SCALE[1]
        vy = flight["obs"][:, 4] * VELOCITY_SCALE[1]
        speeds[reserve] = [float(vy[np.argmax(altitude < h)]) for h in (400.0, 200.0)]
    assert all(late > early for late, early in zip(speeds[0.15], speeds[0.05], strict=True)), speeds


def test_teacher_thrust_reserve_is_validated():
    cfg = config_from_dict({"imitation": {"teacher": "gfold", "teacher_thrust_reserve": 0.2}}, "sd3")
    assert cfg.imitation.teacher_thrust_reserve == 0.2
    with pytest.raises(ValueError, match="imitation.teacher_thrust_reserve"):
        config_from_dict({"imitation": {"teacher_thrust_reserve": 0.9}}, "sd3")


def test_a_teacher_flight_flies_its_labels_and_the_removed_flight_noise_is_refused():
    """The teacher's flight executes its own labels; noise on the labelled flights (DART) is
    no longer a setting: old files read at 0, any other value refused by name."""
    from rocketland.imitation import fly_labelled

    clean = fly_labelled("rocketland/RocketLanding-v0", {"observation": "extended"}, 11, None, (16, 16), {})
    np.testing.assert_array_equal(clean["actions"], clean["teacher_actions"])
    assert config_from_dict({"imitation": {"flight_action_noise": 0.0}}, "sd3") == config_from_dict({}, "sd3")
    with pytest.raises(ValueError, match="imitation.flight_action_noise"):
        config_from_dict({"imitation": {"flight_action_noise": -0.1}}, "sd3")
