"""primitive_b: the thumb (T) detaches, crosses over the object and attaches on the other
side; the other three fingers keep the grasp. Starts from the final states of primitive_a's successful episodes (`apricot states --from-checkpoint`).
Reward: docs/design.md §5 with Table II row A-C."""

from apricot.kernels.reward import params_to_dict, task_params
from apricot.env.task import TaskSpec

TASK = TaskSpec(
  name="primitive_b",
  summary="thumb (T) crosses over the object; Table II row A-C (w_det per cm); starts from primitive_a's final states",
  crossing_finger=0,
  reward=params_to_dict(task_params("b")),
  initial_states="primitive_a",
  episode_length=100,
)
