"""primitive_d: the index finger (I) detaches, crosses over the object and attaches on the other
side; the other three fingers keep the grasp. Starts from the final states of primitive_c's
successful episodes (`apricot states --from-checkpoint`).
Reward: docs/design.md §5 with Table II row D and c_term 0.2, so that holding still from those
starts pays (docs/training.md run D3), r_yaw towards the half turn's end, −7° + 180° (run DY1), and
r_rot from the grasp's up axis (point 61).
PPO: the quiet start of primitive_b and primitive_c (the holding fingers' action std 0.1, the
policy's mean near zero actions), which keeps a grasp of three fingers from being shaken loose,
without the entropy bonus, as primitive_b (run DY1)."""

from apricot.kernels.reward import params_to_dict, task_params
from apricot.env.task import TaskSpec, default_ppo

TASK = TaskSpec(
  name="primitive_d",
  summary="index finger (I) crosses over the object; Table II row D, c_term 0.2, r_yaw; starts from primitive_c's final states",
  crossing_finger=1,
  reward=params_to_dict(task_params("d")),
  initial_states="primitive_c",
  episode_length=100,
  ppo=default_ppo(holding_init_std=0.1, output_init_gain=0.01, entropy_coef=0.0),
)
