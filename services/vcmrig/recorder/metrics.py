"""The move metrics the recorder stores with each recording (from its status stream)."""

from __future__ import annotations

from typing import Any

from vcmrig.recorder.machine import RUNNING_STATES, RecorderConfig, Recording


def default_metrics(
    cols: dict[str, list[Any]], rec: Recording, cfg: RecorderConfig
) -> dict[str, Any]:
    """Move metrics (:func:`vcmrig.core.metrics.compute_move_metrics`) from the status stream.

    The record runs from the move start to the end of the post-settle window, or to the start of
    the next move if that comes first; the reference reaches the target at the first
    ``settling`` status sample (else at the move end).
    """
    import numpy as np

    from vcmrig.core.metrics import compute_move_metrics

    if not cols.get("k"):
        return {}
    k = np.asarray(cols["k"], dtype=np.int64)
    sel = k >= rec.k_start
    states = cols.get("state")
    if rec.k_end is not None and states is not None and len(states) == len(k):
        # the post-settle window ends early when the next (queued) move starts: its samples
        # are not this move's (final error, settling would be measured on the next move)
        k_next = next(
            (kk for kk, st in zip(k.tolist(), states, strict=True)
             if kk >= rec.k_end and st in RUNNING_STATES),
            None,
        )  # fmt: skip
        if k_next is not None:
            sel &= k < k_next
    if not sel.any():
        return {}

    def col(name: str) -> Any:
        values = cols.get(name)
        if values is None or len(values) != len(k):
            return None
        return np.asarray(values, dtype=np.float64)[sel]

    r, y, u = col("r"), col("y"), col("u")
    if r is None or y is None or u is None:
        return {}
    k_sel = k[sel]
    k_ref_end = rec.k_ref_end if rec.k_ref_end is not None else (rec.k_end or int(k_sel[-1]))
    target = rec.target if rec.target is not None else float(r[-1])
    sat = cols.get("saturated")
    result = compute_move_metrics(
        t=(k_sel - rec.k_start) * cfg.T,
        r=r,
        y=y,
        u=u,
        target=target,
        move_end_time=(k_ref_end - rec.k_start) * cfg.T,
        saturated=None if sat is None or len(sat) != len(k) else np.asarray(sat, dtype=bool)[sel],
        band=cfg.settle_band,
        u_pid=col("u_pid"),
        u_ff=col("u_ff"),
        start=rec.start,
    )
    return result.to_dict()
