"""Many stereo frames per kernel call (the throughput mode): several flights, or several
passes over one, detected side by side.

A flight's frames depend on each other through the track (each frame's radius window and
gate come from the positions before it), so one flight is still detected frame after frame;
what runs together is frame ``k`` of every *stream* (a :class:`~throwcli.detect.frame.FrameDetector`
with its own frames). At each step the streams' plans (:meth:`FrameDetector.plan`) are
grouped by flight, background and threshold mode, each group's circles are found by one
:class:`~throwcli.detect.cpu.CpuFrames` call (background, Canny and RANSAC over all its
images in one parallel region each), and every stream finishes its frame
(:meth:`FrameDetector.finish`). A stream's results are exactly those of
:meth:`FrameDetector.detect` on its frames in order.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from throwcli.detect.cpu import CpuFrames
from throwcli.detect.frame import FrameDetector, FrameResult
from throwcli.errors import ParameterError


@dataclass
class Stream:
    """One detector and the frames it detects, in order.

    Attributes
    ----------
    detector : FrameDetector
        A CPU detector (``backend="cpu"``, RANSAC).
    frames : list of int
        Frame numbers of its flight.
    images : callable(k) -> (left, right)
        The subimages of ``frames[k]`` (from memory, or read from disk when called).
    """

    detector: FrameDetector
    frames: list
    images: Callable


def detect_lockstep(streams: list[Stream], on_result: Callable[[int, int, FrameResult], None] | None = None,
                    max_frames: int | None = None) -> int:
    """Detect every stream's frames, frame ``k`` of all streams per step.

    Parameters
    ----------
    streams : list of Stream
        Streams of one flight share kernel calls when their detectors have equal parameters.
    on_result : callable(stream index, k, FrameResult), optional
        Called with every frame's result.
    max_frames : int, optional
        Most frames per kernel call (default: all streams of a group).

    Returns
    -------
    int
        Frames detected.

    Raises
    ------
    ParameterError
        For a detector that is not a CPU RANSAC one.
    """
    for st in streams:
        det = st.detector
        if det.backend != "cpu" or det.params.detector != "ransac":
            raise ParameterError("backend", "the throughput mode runs the cpu backend's RANSAC detector; "
                                 f"got {det.backend} / {det.params.detector}")
    # streams that may share a call: same flight, same parameters
    family = {}
    fam_of = []
    for st in streams:
        key = (id(st.detector.flight), repr(st.detector.params))
        fam_of.append(family.setdefault(key, len(family)))
    pools: dict[tuple, CpuFrames] = {}
    done = 0
    steps = max((len(st.frames) for st in streams), default=0)
    for k in range(steps):
        groups: dict[tuple, list] = {}
        for i, st in enumerate(streams):
            if k >= len(st.frames):
                continue
            fr = st.frames[k]
            left, right = st.images(k)
            det = st.detector
            plan = det.plan(fr, left.shape)
            auto = plan.thresholds is None
            key = (fam_of[i], plan.impl.setup.backgrounds is not None, left.shape, auto)
            groups.setdefault(key, []).append((i, plan, left, right))
        for key, members in groups.items():
            cap = len(members) if max_frames is None else max(1, int(max_frames))
            for c0 in range(0, len(members), cap):
                chunk = members[c0:c0 + cap]
                pool = pools.get(key)
                if pool is None or pool.n < len(chunk):
                    pool = pools[key] = CpuFrames(chunk[0][1].impl.setup, len(chunk))
                jobs = [(plan.frame, left, right, plan.entry.left_offset, plan.entry.right_offset, plan.thresholds,
                         plan.windows, plan.gates) for _, plan, left, right in chunk]
                found = pool.circles(jobs, key[3])
                for s, ((i, plan, _, _), (fits, used)) in enumerate(zip(chunk, found)):
                    res = streams[i].detector.finish(plan, fits, used, impl=pool.slots[s])
                    done += 1
                    if on_result is not None:
                        on_result(i, k, res)
    return done
