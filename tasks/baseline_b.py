"""baseline_b: one policy for the whole half turn with a Hora-style reward (Qi et al.): the
object's yaw rate about the vertical, clipped, minus a penalty on joint-angle change
(docs/design.md §9). Starts from the grasp bank; T = 400 control steps (20 s at 20 Hz)."""

from apricot.env.task import TaskSpec

TASK = TaskSpec(
  name="baseline_b",
  summary="baseline: whole half turn, clipped yaw-rate reward - joint-change penalty (Hora-style); 400 steps",
  crossing_finger=None,
  reward=dict(kind=1, w_rot=1.0, bonus=0.0, c_drop=5.0, w_joint=0.5, rate_clip=0.5, direction=1.0,
              yaw_tolerance=0.2617993877991494, drop_distance=0.04, control_dt=0.05),
  initial_states="sim",
  episode_length=400,
  reward_kind="rotation",
)
