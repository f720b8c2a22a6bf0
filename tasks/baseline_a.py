"""baseline_a: one policy for the whole half turn with an in-hand rotation reward in the style
of Andrychowicz et al. (progress of the object's yaw towards a half turn) plus a bonus while
the target grasp is reached (docs/design.md §9). Starts from the grasp bank; T = 400 control steps
(20 s at 20 Hz: four primitives' worth of time)."""

from apricot.env.task import TaskSpec

TASK = TaskSpec(
  name="baseline_a",
  summary="baseline: whole half turn, rotation-progress reward + grasp bonus (Andrychowicz-style); 400 steps",
  crossing_finger=None,
  reward=dict(kind=0, w_rot=1.0, bonus=1.0, c_drop=5.0, w_joint=0.0, rate_clip=0.5, direction=1.0,
              yaw_tolerance=0.2617993877991494, drop_distance=0.04, control_dt=0.05),
  initial_states="sim",
  episode_length=400,
  reward_kind="rotation",
)
