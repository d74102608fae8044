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


@pytest.fixture(scope="session", autouse=True)
def _keep_render_context():
    """Hold one CPU render system for the whole run: SAPIEN's render context (and its ~8 s of shader
    compilation on lavapipe) lives only while some render system does, so without this every test
    that builds a camera env after the previous ones were closed pays it again."""
    import sapien
    from mani_skill.envs.utils.system.backend import parse_sim_and_render_backend

    try:
        system = sapien.render.RenderSystem(parse_sim_and_render_backend("physx_cpu", "cpu").render_device)
    except Exception:  # no rendering device: the camera tests report it themselves
        system = None
    yield system
