"""The mission's communication-loss windows as link masks (pure).

Both ``simulate`` and ``fly`` apply them, so a paper scenario such as "the leader's data is
lost from 400 to 800 s" means the same offline and on the wire.
"""

from __future__ import annotations

import numpy as np

from gcs_formation.mission.schema import Mission


def link_status(mission: Mission, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Which links carry data at ``t_s`` under the mission's comm-loss windows.

    Returns ``leader_up`` (n,) and ``neighbor_up`` (n, n) (row i hears row j).
    """
    ids = list(mission.vehicle_ids)
    n = len(ids)
    leader_up = np.ones(n, dtype=bool)
    neighbor_up = np.ones((n, n), dtype=bool)
    for w in mission.faults.comm_loss:
        if not (w.start_s <= t_s < w.end_s):
            continue
        receivers = range(n) if w.to == "all" else [ids.index(v) for v in w.to]
        for r in receivers:
            if w.source == "leader" or w.source == mission.leader.vehicle_id:
                leader_up[r] = False
            if w.source != "leader":
                neighbor_up[r, ids.index(w.source)] = False
    return leader_up, neighbor_up
