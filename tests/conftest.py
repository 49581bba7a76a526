"""Shared fixtures: the device list (CUDA cases skip without a GPU), seeding, hypothesis profile."""
from __future__ import annotations

import os

import pytest
import torch

try:
    from hypothesis import settings

    # Derandomized and capped so the suite is reproducible and fits the CI budget (docs/conventions.md, tests).
    settings.register_profile("ci", deadline=None, derandomize=True, max_examples=25, print_blob=True)
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
except ImportError:  # hypothesis is a test extra; its tests skip without it
    pass

HAS_CUDA = torch.cuda.is_available()
CUDA_SKIP = pytest.mark.skipif(not HAS_CUDA, reason="needs a CUDA device (run scripts/gpu_check.sh on a GPU machine)")

DEVICES = [pytest.param("cpu", id="cpu"), pytest.param("cuda", id="cuda", marks=[pytest.mark.cuda, CUDA_SKIP])]


@pytest.fixture(params=DEVICES)
def device(request):
    return request.param


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    yield
