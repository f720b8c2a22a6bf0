"""primitive_a: the ring finger (R) detaches, crosses over the object and attaches on the other
side; the other three fingers keep the grasp. Starts from the simulated initial-state bank (`apricot states`).
Reward: docs/design.md §5 with Table II row A-C.
Student: φ and the student's own copy of π fit to the teacher's latent and actions (loss both,
train_pi), since this teacher steers by its privileged latent (docs/training.md points 51, 56)."""

from apricot.kernels.reward import params_to_dict, task_params
from apricot.env.task import TaskSpec

TASK = TaskSpec(
  name="primitive_a",
  summary="ring finger (R) crosses over the object; Table II row A-C (w_det per cm); starts from the grasp bank",
  crossing_finger=3,
  reward=params_to_dict(task_params("a")),
  initial_states="sim",
  episode_length=100,
  student={"loss": "both", "train_pi": True},
)
