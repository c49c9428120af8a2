"""The benchmark's numpy reference and the env compute the same step."""

from __future__ import annotations

import numpy as np
import torch
from torchrl.envs.utils import step_mdp

from benchmarks.numpy_reference import NumpyStereoNav
from torchrl_stereonav import StereoNavEnv


def test_numpy_reference_matches_the_env():
    env = StereoNavEnv(batch_size=[32], seed=0, from_pixels=True, max_episode_steps=1000,
                       privileged_observations=True)
    td = env.reset()
    ref = NumpyStereoNav(env.config, env.pose.numpy().copy(), env.target_position.numpy().copy())
    generator = torch.Generator().manual_seed(0)
    lost_any = False
    for _ in range(25):
        action = torch.randint(0, 5, (32,), generator=generator)
        td["action"] = action
        out = env.step(td)
        expected = ref.step(action.numpy())
        nxt = out["next"]
        alive = ~nxt["terminated"].squeeze(-1).numpy()
        for key in ("x_left", "x_right", "pseudo_disparity", "pixels_left", "pixels_right"):
            assert np.array_equal(nxt[key].numpy()[alive], expected[key][alive]), key
        for key in ("reward", "terminated", "lost"):
            assert np.array_equal(nxt[key].numpy(), expected[key]), key
        np.testing.assert_allclose(nxt["pose"].numpy(), expected["pose"], atol=1e-12)
        lost_any |= bool(expected["lost"].any())
        td = step_mdp(out)
    assert lost_any
