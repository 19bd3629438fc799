"""A policy loop over clash.VectorVlnEnv, as a PyTorch user writes one: here a handcrafted
policy (forward unless the front depth is close, then turn; stop after 60 actions), run on
4 environments of the built-in world's val_unseen split, with the VLN-CE metrics of each
finished episode from `info`.

    pip install ./python && python examples/python/policy_loop.py
"""

import numpy as np

import clash

N_ENVS, EPISODES = 4, 20
env = clash.VectorVlnEnv(N_ENVS, split="val_unseen", limit=EPISODES, rgb_px=0, depth_px=64)
obs = env.reset()
steps = np.zeros(N_ENVS, dtype=int)
finished = []
while len(finished) < EPISODES:
    front = obs["depth"][:, 0, 24:40, 24:40, 0].mean(axis=(1, 2))  # view 0 looks ahead
    actions = np.where(front > 1.0, clash.MOVE_FORWARD, clash.TURN_LEFT)
    actions[steps >= 60] = clash.STOP
    obs, rewards, terminated, truncated, infos = env.step(actions)
    steps += 1
    for i, info in enumerate(infos):
        if info:  # this environment finished an episode (and is already on its next)
            finished.append(info)
            steps[i] = 0
print(f"{len(finished)} episodes: SR {np.mean([f['sr'] for f in finished]):.3f}, "
      f"SPL {np.mean([f['spl'] for f in finished]):.3f}, NE {np.mean([f['ne'] for f in finished]):.2f} m")
