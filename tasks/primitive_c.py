"""primitive_c: the middle finger (M) detaches, crosses over the object and attaches on the other
side; the other three fingers keep the grasp. Starts from the final states of primitive_b's successful episodes (`apricot states --from-checkpoint`).
Reward: docs/design.md §5 with Table II row A-C and c_term 0.2 (holding still from primitive_b's
final states then pays, run C6), r_yaw towards the half turn's third quarter, −7° + 135° (run CY2),
r_rot from the grasp's up axis, and r_span for a grasp the thumb, middle and ring fingers hold once
primitive_d lifts the index finger (runs CS2, CT2).
PPO: primitive_b's quiet start (the holding fingers' action std 0.1, the policy's mean near zero
actions), with which run C5 trained primitive_c from the chain's starts (docs/training.md)."""

from apricot.kernels.reward import params_to_dict, task_params
from apricot.env.task import TaskSpec, default_ppo

TASK = TaskSpec(
  name="primitive_c",
  summary="middle finger (M) crosses over the object; Table II row A-C (w_det per cm, c_term 0.2, r_yaw, r_span); starts from primitive_b's final states",
  crossing_finger=2,
  reward=params_to_dict(task_params("c")),
  initial_states="primitive_b",
  episode_length=100,
  ppo=default_ppo(holding_init_std=0.1, output_init_gain=0.01),
)
