import os
import sys

import pytest
import torch

os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
sys.path.insert(0, os.path.dirname(__file__))
# One torch thread: these tests run one env at a time, where threads only add overhead.
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
