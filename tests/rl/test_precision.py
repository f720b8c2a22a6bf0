"""--matmul: TF32 or full FP32 matmuls for the learner on a GPU; the CPU is never changed."""

import pytest
import torch

from apricot.errors import ApricotError
from apricot.rl.precision import set_matmul


@pytest.fixture
def restore_precision():
  before = torch.get_float32_matmul_precision()
  yield
  torch.set_float32_matmul_precision(before)


def test_gpu_runs_get_the_precision_asked_for(restore_precision):
  set_matmul("tf32", "cuda:0")
  assert torch.get_float32_matmul_precision() == "high"
  set_matmul("fp32", "cuda")
  assert torch.get_float32_matmul_precision() == "highest"


def test_cpu_runs_leave_torch_as_it_is(restore_precision):
  torch.set_float32_matmul_precision("highest")
  set_matmul("tf32", "cpu")
  assert torch.get_float32_matmul_precision() == "highest"


def test_unknown_precision_is_refused():
  with pytest.raises(ApricotError, match="--matmul must be one of tf32, fp32, got 'bf16'"):
    set_matmul("bf16", "cpu")
