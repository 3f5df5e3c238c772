"""The sender's log in the sim's checkpoint: transitions as JSON objects (the sim checkpoints as JSON)."""

from __future__ import annotations

import numpy as np

from dac_ros.types import Transition


def transition_to_json(t: Transition) -> dict:
    return {"seq": t.seq, "actor_id": t.actor_id, "episode_id": t.episode_id, "step": t.step,
            "policy_version": t.policy_version, "task": t.task, "obs": t.obs.tolist(), "action": t.action.tolist(),
            "reward": t.reward, "true_reward": t.true_reward, "next_obs": t.next_obs.tolist(),
            "terminated": t.terminated, "truncated": t.truncated}


def transition_from_json(d: dict) -> Transition:
    return Transition(int(d["seq"]), str(d["actor_id"]), int(d["episode_id"]), int(d["step"]),
                      int(d["policy_version"]), str(d["task"]), np.asarray(d["obs"], np.float32),
                      np.asarray(d["action"], np.float32), float(d["reward"]), float(d["true_reward"]),
                      np.asarray(d["next_obs"], np.float32), bool(d["terminated"]), bool(d["truncated"]))
