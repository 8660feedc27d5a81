"""Saved neighbour lists (numpy): the slots a saved state needs, and full lists (each pair in both
rows, from states saved before the half lists) turned into half lists."""
from __future__ import annotations

import numpy as np


def slots_needed(arrays: dict, cur: int) -> int:
    """Slots per row that hold both saved list buffers and the reverse rows of buffer `cur`."""
    nbr, nbr_n = arrays["nbr"], arrays["nbr_n"]
    used = np.arange(nbr.shape[2])[None, :] < nbr_n[cur][:, None]
    partners = np.bincount(nbr[cur][used], minlength=nbr.shape[1])
    return int(max(nbr_n.max(initial=0), partners.max(initial=0)))


def half_lists(arrays: dict) -> dict:
    """Arrays whose lists hold each pair once: a list buffer saved full (each pair in both rows)
    keeps the lower index's row and spring; unchanged when they already do."""
    nbr, nbr_n = arrays["nbr"], arrays["nbr_n"]
    used = np.arange(nbr.shape[2])[None, None, :] < nbr_n[:, :, None]
    owner = np.broadcast_to(np.arange(nbr.shape[1])[None, :, None], nbr.shape)
    keep = used & (nbr > owner)
    for b in range(2):
        if not _each_pair_twice(owner[b][used[b]], nbr[b][used[b]]):
            keep[b] = used[b]
    if np.array_equal(keep, used):
        return arrays
    order = np.argsort(~keep, axis=2, kind="stable")  # kept slots first, in their order
    out = dict(arrays, nbr=np.take_along_axis(nbr, order, axis=2).astype(np.int32), nbr_n=keep.sum(axis=2).astype(np.int32))
    if arrays["xi"].shape[1:3] == nbr.shape[1:3]:
        out["xi"] = np.take_along_axis(arrays["xi"], order[..., None], axis=2)
    return out


def _each_pair_twice(owner: np.ndarray, partner: np.ndarray) -> bool:
    """Whether list entries (owner, partner) hold every pair in both rows (a full list)."""
    forward = np.sort(owner.astype(np.int64) << 32 | partner)
    backward = np.sort(partner.astype(np.int64) << 32 | owner)
    return len(forward) > 0 and np.array_equal(forward, backward)
