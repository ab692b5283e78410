"""Model selection among training restarts: keep, per segment, the initialisation whose rollout
best tracks the demonstration it was trained on.

Why: the hybrid loss has seed-dependent local minima that it cannot tell apart. On the PyBullet
`square` task two of three seeds learned a first segment that cuts the demo's last, vertical
8 cm onto the nut's handle (4.5-4.9 cm off the demo at worst, the good seed 1.6 cm) with final
losses alike (0.017-0.028); the hand then swept into the nut. The loss looks at short
(`horizon`-step) rollouts from the samples; what matters on the robot is the whole rollout from
the segment's start, so that is what the selection scores. It uses only the training demo, as a
held-in criterion: no evaluation episode, no simulator.

Score of one policy (metres, smaller is better): the symmetric Hausdorff distance between its
rollout from the segment's start and the demo's polyline (the resampled training samples),
i.e. max(farthest rollout point from the demo, farthest demo point from the rollout), plus the
overshoot: how far the rollout gets past the subgoal along the demo's direction of arrival.
Near the subgoal a centimetre matters more than anywhere else: a square-task snapshot that
tracked within 1.4 cm went 1.3 cm below its grasp pose, where the fingers met the table and the
arm stalled 2.3 cm from the subgoal (traced); arriving past the subgoal means pushing into
whatever the demo stopped short of (table, fixture, the object). It counts within NEAR of the
subgoal, where the demo's final span is the approach. The
rollout is forward Euler at the demo's own time step (the executor's rate) for at most
ROLLOUT_DURATIONS segment durations, and stops where the executor would switch (within
`radius` of the subgoal). A rollout that never gets there scores NOT_REACHED plus its final
distance, so any policy that arrives beats every policy that does not.
"""

import numpy as np

from skills import polyline, snds

ROLLOUT_DURATIONS = 3.0
NEAR = 0.03            # m: the overshoot counts within this distance of the subgoal
NOT_REACHED = 1.0       # m, added to the score of a rollout that never reaches the switch radius


def tracking_errors(params: dict, structure: snds.Structure, sets: list, radius: float) -> np.ndarray:
    """(K,) score of each policy row of `params` against its training set `sets[k]`."""
    starts = np.stack([t.demo[0] for t in sets])[:, None]                  # (K, 1, d)
    length = np.array([t.length for t in sets])
    step = np.array([t.dt / t.duration for t in sets])[:, None, None]     # normalised time per tick
    inside = (radius / length)[:, None]                                 # switch radius, normalised
    C = snds.constants(params, structure)
    steps = int(np.ceil(ROLLOUT_DURATIONS / step.min()))
    z, path = starts, [starts[:, 0]]
    arrived = np.linalg.norm(starts[:, 0], axis=-1) <= inside[:, 0]
    for _ in range(steps):
        moving = ~arrived
        z = np.where(moving[:, None, None], z + step * snds.forward(params, C, structure, z), z)
        path.append(z[:, 0])
        arrived |= np.linalg.norm(z[:, 0], axis=-1) <= inside[:, 0]
        if arrived.all():
            break
    path = np.stack(path, axis=1)                                       # (K, S, d); frozen points repeat
    demo = np.stack([t.demo for t in sets])                             # (K, M, d)
    away = polyline.distance(path, demo).max(-1)
    missed = np.linalg.norm(demo[:, :, None] - path[:, None], axis=-1).min(-1).max(-1)
    last = demo[:, -2]                                                  # on the demo's final span
    arrival = -last / np.maximum(np.linalg.norm(last, axis=-1, keepdims=True), 1e-30)
    # only near the subgoal, where the demo's last span is the approach: farther out the
    # half-space "past the subgoal" says nothing (a carry starts below its place pose)
    near = np.linalg.norm(path, axis=-1) <= (NEAR / length)[:, None]
    overshoot = np.maximum(np.where(near, (path * arrival[:, None]).sum(-1), 0.0).max(-1), 0.0)
    score = (np.maximum(away, missed) + overshoot) * length
    final = np.linalg.norm(path[:, -1], axis=-1) * length
    return np.where(arrived, score, NOT_REACHED + final)

