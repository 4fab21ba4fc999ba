"""The names the pipeline and the tests outside the engine still import from here (re-exports).

They lived here before the engine was split by subject (state, step, numpy_engine, numba_engine, episodes,
online); new code imports them from their own modules.
"""

from alsl_cli.engine.online import BankTask, TaskRecord, run_online
from alsl_cli.engine.state import S_TRAIN, OnlineSettings
from alsl_cli.engine.step import fit_initial_actor, sample_contexts

__all__ = ["S_TRAIN", "BankTask", "OnlineSettings", "TaskRecord", "fit_initial_actor", "run_online",
           "sample_contexts"]
