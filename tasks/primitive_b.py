"""primitive_b: the thumb (T) detaches, crosses over the object and attaches on the other
side; the other three fingers keep the grasp. Starts from the final states of primitive_a's successful episodes (`apricot states --from-checkpoint`).
Reward: docs/design.md §5 with Table II row A-C; the thumb's pointing angle joins the finger-angle
termination once it is attached (angle_term_stage = 3): it comes down the far side pointing sideways,
and primitive_a leaves the holding fingers only about 50 degrees of theta1 (docs/training.md, run B6)."""

from apricot.kernels.reward import params_to_dict, task_params
from apricot.env.task import TaskSpec

TASK = TaskSpec(
  name="primitive_b",
  summary="thumb (T) crosses over the object; Table II row A-C (w_det per cm); starts from primitive_a's final states",
  crossing_finger=0,
  reward=params_to_dict(task_params("b", angle_term_stage=3.0)),
  initial_states="primitive_a",
  episode_length=100,
)
