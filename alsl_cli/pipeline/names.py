"""Every name alsl gives a file, a folder, an artifact schema, a dataset and an attribute, defined once.

The vocabulary of what it writes.

The stages write with these names and the reports read with them; the files on disk keep them, so changing one
changes the format (and needs a new schema version in :data:`alsl_cli.pipeline.artifacts.SCHEMA_VERSIONS`). The
keys of the two ``summary.json`` files are the fields of :class:`alsl_cli.pipeline.summary.RunSummary` and
:class:`~alsl_cli.pipeline.summary.BankRecord` (their :class:`~alsl_cli.pipeline.summary.Keys`), not repeated here.
Which datasets a reader requires, and of which shape, is :mod:`alsl_cli.pipeline.artifacts`' (``*_REQUIRED``).
"""

from __future__ import annotations

__all__ = ["RUN_FILE", "SUMMARY_FILE", "BANK_FILE", "TASK_FILE", "JOB_MARKER", "LOCK_FILE", "MULTIRUN_FILE",
           "HYDRA_DIR", "HYDRA_CONFIG", "HYDRA_OVERRIDES", "REPORT_STEM", "COMPARISON_STEM", "SWEEP_STEM", "OFFLINE", "BANKS", "ONLINE", "MULTIRUN", "REPORTS",
           "TASK_SCHEMA", "BANK_SCHEMA", "RUN_SCHEMA", "STATUS", "ALLOW_NONFINITE", "SHAPE", "NO_SHAPE", "Run",
           "Task", "Bank", "Cost", "Frozen", "Marker"]

# files
RUN_FILE = "run.h5"                  # an online run (schema alsl.run)
SUMMARY_FILE = "summary.json"        # beside run.h5 (a RunSummary) and beside bank.h5 (a BankRecord)
BANK_FILE = "bank.h5"                # a task bank (schema alsl.bank)
TASK_FILE = "task.h5"                # an offline task (schema alsl.task)
JOB_MARKER = ".alsl_job.json"        # how a sweep job ended, in its Hydra job folder (alsl_cli.pipeline.jobs)
LOCK_FILE = ".alsl.lock"             # the one-writer lock of a run, task, bank or sweep folder
MULTIRUN_FILE = "multirun.yaml"      # Hydra's record of a sweep, in the sweep folder
HYDRA_DIR = ".hydra"                 # a sweep job's Hydra record: HYDRA_CONFIG and HYDRA_OVERRIDES in it
HYDRA_CONFIG = "config.yaml"
HYDRA_OVERRIDES = "overrides.yaml"

# the documents of a report (<stem>.md, .html, and .csv for comparison and sweep)
REPORT_STEM, COMPARISON_STEM, SWEEP_STEM = "report", "comparison", "sweep"

# folders of a store (store.root)
OFFLINE = "offline"                  # offline/<task>/task.h5
BANKS = "bank"                       # bank/<bank>/bank.h5 and summary.json
ONLINE = "online"                    # online/<run.name>/run.h5 and summary.json
MULTIRUN = "multirun"                # multirun/<sweep>/<job>/
REPORTS = "reports"                  # reports/<run or compare-<folder> or sweep-<folder>>/

# artifact schemas
TASK_SCHEMA, BANK_SCHEMA, RUN_SCHEMA = "alsl.task", "alsl.bank", "alsl.run"

# attributes of every schema
STATUS = "status"                    # complete | interrupted | diverged (absent: complete, files before it)
ALLOW_NONFINITE = "allow_nonfinite"  # exempts a dataset, group or file from the finiteness check
SHAPE = "shape"                      # an obstacle's shape type (its sizes beside it: alsl_cli.model.shapes)
NO_SHAPE = "none"                    # the SHAPE of a task without an obstacle (a validation task)


class Run:
    """run.h5 (``alsl.run``): the time series at the root, a group per obstacle, task window and online task."""

    # root datasets: time [s], state, reference, error x - x_d, control, HJB residual, safe set and clearance per
    # obstacle, and the critic weights on their own (decimated) time axis
    T, X, X_D, E, U, E_HJB = "t", "x", "x_d", "e", "u", "e_hjb"
    BARRIER, CLEARANCE, CRITIC_T, CRITIC_WEIGHTS = "barrier", "clearance", "critic_t", "critic_weights"
    # root attributes
    SCENARIO, METHOD, SEED, DT = "scenario", "method", "seed", "dt"
    AGENT_RADIUS, OBSTACLE_NAMES, FEATURE_NAMES = "agent_radius", "obstacle_names", "feature_names"
    # groups and what is in them
    OBSTACLES, TASKS, ONLINE_BANK = "obstacles", "tasks", "online_bank"
    POSITION = "position"                      # obstacles/<name>/position; the group's attrs: KIND and the shape
    CANDIDATES, COST = "candidates", "cost"    # tasks/<k>/: the bank tasks valued, J of each, and its terms
    KIND, OBSTACLE, START, END = "kind", "obstacle", "start", "end"   # tasks/<k> attributes
    GLOBAL_INDEX, SELECTED, SELECTION_COST = "global_index", "selected", "selection_cost"

    @staticmethod
    def obstacle(name: str) -> str:
        """The group of obstacle `name`."""
        return f"{Run.OBSTACLES}/{name}"

    @staticmethod
    def task(k: int | str) -> str:
        """The group of task window `k` (1-based; ``tasks/01``), or of the window named `k` (``"01"``)."""
        return f"{Run.TASKS}/{k:02d}" if isinstance(k, int) else f"{Run.TASKS}/{k}"

    @staticmethod
    def online_task(name: str) -> str:
        """The group of a task this run learned (mean, cov, fisher, probe states, frame, as a bank task's)."""
        return f"{Run.ONLINE_BANK}/{name}"


class Task:
    """task.h5 (``alsl.task``): the trained critic and actor, the training record, the probe states."""

    CRITIC_WEIGHTS, CRITIC_INIT, CRITIC_SAMPLES = "critic/weights", "critic/init", "critic/samples"
    CRITIC_EXPONENTS, CRITIC_FEATURE_NAMES, CRITIC_FRAME = "critic/exponents", "critic/feature_names", "critic/frame"
    ACTOR_WEIGHTS, PROBE_STATES = "actor/weights", "probe/states"
    TRAIN = "train"                                     # train/<diagnostic> beside these:
    RESIDUAL, CHECKPOINTS = "train/residual", "train/checkpoints"
    MIN_CLEARANCE, COLLISIONS = "train/min_clearance", "train/collisions"
    COLUMNS = "columns"                                 # probe/states attribute: its column names
    # root attributes
    NAME, KIND, METHOD, STOP_REASON, CONFIG_HASH = "task", "kind", "method", "stop_reason", "config_hash"
    BASIS, PLANT, N, M, AGENT_RADIUS, T_END = "basis", "plant", "n", "m", "agent_radius", "t_end"
    PLANT_SIGNATURE = "plant_signature"   # JSON: `stages.plant_signature` when it was trained

    @staticmethod
    def train(key: str) -> str:
        """The dataset of training diagnostic `key`."""
        return f"{Task.TRAIN}/{key}"


class Bank:
    """bank.h5 (``alsl.bank``): the critic basis and a group per task."""

    EXPONENTS, TASKS = "exponents", "tasks"
    MEAN, COV, FISHER, PROBE_STATES = "mean", "cov", "fisher", "probe_states"   # tasks/<name>/ datasets
    WEIGHTS, FRAME, FROZEN = "weights", "frame", "frozen"                       # frozen/<critic>: episode costs
    KIND, INDEX, STOP_REASON = "kind", "index", "stop_reason"                   # tasks/<name> attributes
    # root attributes: its name, its task names, the cost and the plant its tasks were learned for (JSON), and
    # its Fisher diagonals' form (raw | normalised; absent: raw)
    NAME, TASK_NAMES, COST, PLANT, FISHER_FORM = "bank", "tasks", "cost", "plant", "fisher_form"

    @staticmethod
    def task(name: str) -> str:
        """The group of bank task `name`."""
        return f"{Bank.TASKS}/{name}"


class Cost:
    """The keys of a bank's cost (bank.h5's COST attribute as JSON, the bank summary's ``cost``).

    Its config name, Q, R^-1 and the barrier gain its tasks were learned with.
    """

    NAME, Q, R_INV, BARRIER_GAIN = "name", "Q", "R_inv", "barrier_gain"


class Marker:
    """The keys of a sweep job's JOB_MARKER: the command, how it ended, where it wrote, and a failure's error."""

    COMMAND, STATUS, WHERE = "command", "status", "where"
    ERROR, TYPE, TRACEBACK = "error", "type", "traceback"


class Frozen:
    """The critics of the frozen-weight test (bank.h5's ``frozen/<critic>``, the bank summary's columns)."""

    INIT, BANK_MEAN = "init", "bank_mean"
