"""
What ``pam identify run`` writes and ``pam identify fit`` reads, and the verbs' error.

The topics the experiment drives and watches (relative: a namespace applies), the files
of a run directory (DIR/experiment.yaml, the bag directory DIR/run), and
``IdentifyError``, which both verbs raise for a one-line message.
"""

SETPOINT_TOPIC = "muscle/pressure_setpoint"
JOINT_STATES_TOPIC = "joint_states"
CURRENT_TOPIC = "valve/current_command"  # what the valve applied (sim, driver)
MUSCLE_JOINT = "muscle"
BAG_NAME = "run"  # the bag directory in DIR (metadata.yaml + run_0.mcap)
EXPERIMENT_FILE = "experiment.yaml"


class IdentifyError(RuntimeError):
    """Anything that stops a verb with a one-line message (exit 1)."""
