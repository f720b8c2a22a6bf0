"""primitive_c: the middle finger (M) detaches, crosses over the object and attaches on the other
side; the other three fingers keep the grasp. Starts from the final states of primitive_b's successful episodes (`apricot states --from-checkpoint`).
Reward: docs/design.md §5 with Table II row A-C."""

from apricot.kernels.reward import params_to_dict, task_params
from apricot.env.task import TaskSpec

TASK = TaskSpec(
  name="primitive_c",
  summary="middle finger (M) crosses over the object; Table II row A-C (w_det per cm); starts from primitive_b's final states",
  crossing_finger=2,
  reward=params_to_dict(task_params("c")),
  initial_states="primitive_b",
  episode_length=100,
)
