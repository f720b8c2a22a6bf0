"""primitive_b: the thumb (T) detaches, crosses over the object and attaches on the other
side; the other three fingers keep the grasp. Starts from the final states of primitive_a's successful episodes (`apricot states --from-checkpoint`).
Reward: docs/design.md §5 with Table II row A-C and primitive_b's DEFAULT_CHANGES: w_att = 10, and the
thumb's pointing angle joins the finger-angle termination once it is attached (angle_term_stage = 3),
since it comes down the far side pointing sideways (docs/training.md, runs B6, B7).
PPO: the holding fingers start with action std 0.1 (the thumb 0.5) and the policy's mean near zero
actions, which hold the start (runs B26, B27: under rsl-rl's initialisation the mean ended 127 of 128 episodes),
and no entropy bonus, which at 32,768 worlds widened that noise until the thumb stopped crossing
(runs B28-B30).
Student: as primitive_a's (loss both, train_pi), its teacher steering by the latent too."""

from apricot.kernels.reward import params_to_dict, task_params
from apricot.env.task import TaskSpec, default_ppo

TASK = TaskSpec(
  name="primitive_b",
  summary="thumb (T) crosses over the object; Table II row A-C (w_det per cm, w_att = 10, the thumb in Θ1 once attached); starts from primitive_a's final states",
  crossing_finger=0,
  reward=params_to_dict(task_params("b")),
  initial_states="primitive_a",
  episode_length=100,
  ppo=default_ppo(holding_init_std=0.1, output_init_gain=0.01, entropy_coef=0.0),
  student={"loss": "both", "train_pi": True},
)
