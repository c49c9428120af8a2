"""Training and testing: the loop (:mod:`.loop`), checkpoints (:mod:`.checkpoint`; what they
hold beside the components' state, records and per-run slices: :mod:`.state`) and the greedy
tests (:mod:`.evaluation`)."""

from torchrl_stereonav.config import AgentConfig, EvalConfig
from torchrl_stereonav.training.checkpoint import load_checkpoint, save_checkpoint, trainer_from_checkpoint, trainer_from_checkpoints
from torchrl_stereonav.training.evaluation import LOOP_TAIL, evaluate, evaluation_starts, oracle_actions, replay
from torchrl_stereonav.training.loop import OnlineTrainer
from torchrl_stereonav.training.state import (
    RECORD_KEYS, cat_records, concat_runs, empty_records, log_records, records_from_tensors, records_to_tensors,
    select_run, sort_records,
)  # fmt: skip

__all__ = [
    "AgentConfig",
    "EvalConfig",
    "LOOP_TAIL",
    "OnlineTrainer",
    "RECORD_KEYS",
    "cat_records",
    "concat_runs",
    "empty_records",
    "evaluate",
    "evaluation_starts",
    "load_checkpoint",
    "oracle_actions",
    "log_records",
    "records_from_tensors",
    "records_to_tensors",
    "replay",
    "save_checkpoint",
    "select_run",
    "sort_records",
    "trainer_from_checkpoint",
    "trainer_from_checkpoints",
]
