"""Closed-loop evaluation: rollouts -> EpisodeRecord, success tables with Wilson intervals, robustness, paper tables."""

from gaudp.evaluate.episode import record_episode, rollout_record
from gaudp.evaluate.eval import EvalConfig, EvalReport, evaluate
from gaudp.evaluate.observation import agent_cameras, policy_input_keys, policy_observation, policy_state
from gaudp.evaluate.policy_source import build_source, load_eval_policy
from gaudp.evaluate.result_files import find_results
from gaudp.evaluate.robustness import PERTURBATIONS, check_perturbations, make_perturbation
from gaudp.evaluate.rollout import RolloutConfig, rollout
from gaudp.evaluate.sources import (
    Act,
    ActionSource,
    ExpertReplaySource,
    HoldSource,
    PolicySource,
    ReplaySource,
)
from gaudp.evaluate.stats import summarize_episodes, wilson_interval
from gaudp.evaluate.tables import build_tables, write_tables
from gaudp.evaluate.training_data import training_seeds

__all__ = [
    "PERTURBATIONS",
    "Act",
    "ActionSource",
    "EvalConfig",
    "EvalReport",
    "ExpertReplaySource",
    "HoldSource",
    "PolicySource",
    "ReplaySource",
    "RolloutConfig",
    "agent_cameras",
    "build_source",
    "build_tables",
    "find_results",
    "check_perturbations",
    "evaluate",
    "load_eval_policy",
    "make_perturbation",
    "policy_input_keys",
    "policy_observation",
    "policy_state",
    "record_episode",
    "rollout",
    "rollout_record",
    "summarize_episodes",
    "training_seeds",
    "wilson_interval",
    "write_tables",
]
