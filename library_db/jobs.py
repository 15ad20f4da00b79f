"""The precompute job queue in the ``jobs`` table (pending → running → done/failed).

Exactly-once storage rests on two rules:

* a finished point's trajectory row and its job's final state are written in **one
  transaction** (:func:`commit_batch`), so after a crash a point is either fully stored
  or still queued;
* jobs found ``running`` when a run starts belonged to a dead run and nothing of theirs
  was committed, so :func:`requeue` puts them back to ``pending``.

The unique ``(library_id, grid_index)`` constraints on both tables are the backstop.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from sqlalchemy import delete, func, select, update
from sqlalchemy.orm import Session

from library_db.codec import decode, encode
from library_db.models import Job, Trajectory, utcnow
from library_db.write import bump_revision


def register_points(session: Session, library_id: int, points: np.ndarray) -> tuple[np.ndarray, int]:
    """Give every point a job; points already queued (bit-identical x0) keep theirs.

    Returns the grid index of each point and how many were new. New points are
    numbered after the library's largest index, so a second grid extends a library
    and re-registering the same grid is a no-op.
    """
    existing = {bytes(x): gi for gi, x in session.execute(select(Job.grid_index, Job.x0).where(Job.library_id == library_id))}
    nxt = max(existing.values(), default=-1) + 1
    index = np.empty(len(points), dtype=np.int64)
    new = []
    for i, p in enumerate(np.asarray(points, dtype=float)):
        data, shape = encode(np.ravel(p), "x0")
        if data in existing:
            index[i] = existing[data]
            continue
        new.append({"library_id": library_id, "grid_index": nxt, "x0": data, "x0_shape": shape, "state": "pending", "attempts": 0, "created_at": utcnow()})
        existing[data] = index[i] = nxt
        nxt += 1
    if new:
        session.execute(Job.__table__.insert(), new)
    return index, len(new)


def requeue(session: Session, library_id: int, *, failed: bool = False) -> None:
    """``running`` → ``pending`` (left over by a killed run); also ``failed`` when asked."""
    states = ["running", "failed"] if failed else ["running"]
    session.execute(update(Job).where(Job.library_id == library_id, Job.state.in_(states)).values(state="pending"))


def counts(session: Session, library_id: int) -> dict[str, int]:
    rows = session.execute(select(Job.state, func.count()).where(Job.library_id == library_id).group_by(Job.state)).all()
    return {state: int(n) for state, n in rows}


def pending(session: Session, library_id: int) -> list[tuple[int, np.ndarray]]:
    """``[(grid_index, x0), ...]`` of the pending jobs, by grid index."""
    rows = session.execute(
        select(Job.grid_index, Job.x0, Job.x0_shape).where(Job.library_id == library_id, Job.state == "pending").order_by(Job.grid_index)
    ).all()
    return [(int(gi), decode(x, sh, f"job {gi}.x0")) for gi, x, sh in rows]


def commit_batch(session: Session, library_id: int, started: Sequence[int], finished: Sequence[tuple[Trajectory, int]]) -> None:
    """Record one batch inside the caller's transaction.

    ``started``: grid indices handed to workers since the last batch (→ ``running``).
    ``finished``: ``(trajectory row, attempts)`` pairs; each row replaces any earlier row
    of its grid point (a retried failure) and moves its job to ``done`` or ``failed``.
    """
    now = utcnow()
    done_idx = {row.grid_index for row, _ in finished}
    still_running = [gi for gi in started if gi not in done_idx]
    if still_running:
        session.execute(
            update(Job).where(Job.library_id == library_id, Job.grid_index.in_(still_running)).values(state="running", started_at=now)
        )
    if finished:
        session.execute(delete(Trajectory).where(Trajectory.library_id == library_id, Trajectory.grid_index.in_(done_idx)))
        rows = [row for row, _ in finished]
        session.add_all(rows)
        session.flush()
        for row, attempts in finished:
            failed = row.status == "failed"
            session.execute(
                update(Job)
                .where(Job.library_id == library_id, Job.grid_index == row.grid_index)
                .values(
                    state="failed" if failed else "done",
                    attempts=Job.attempts + attempts,
                    trajectory_id=row.id,
                    last_error=row.message if failed else None,
                    finished_at=now,
                )
            )
    bump_revision(session, library_id)


__all__ = ["register_points", "requeue", "counts", "pending", "commit_batch"]
