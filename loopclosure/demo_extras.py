"""The demo's extra steps (the ``run_demo_extras`` hook), run beside the detection in a second process.

The demo's detection and an integration's pipeline (the SLAM run) each keep one core busy and
share nothing but the generated drive, so on a machine with two free cores they run at once: the
extras in a spawned process, their progress relayed to the caller's callback. The detection
renders every frame's image anyway and is the shorter of the two, so it also generates each
frame's scan and sends both ahead (``SensorFeed``); the extras' drive (``FedSequence``) takes them
from there and renders only what did not come. They run in this process instead, after the
detection, where only one core is free or an implementation was registered at run time (a
spawned process loads the installed entry points again, and would not see it).
"""

from __future__ import annotations

import os
import pickle
import queue
import threading
import traceback
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

from . import plugins
from .errors import PluginError
from .hookspecs import Progress
from .sim.sequence import SimSequence

FEED_FRAMES = 24  # frames sent ahead at most (image, labels, depth and scan: about 60 MB at 640x480)
FEED_WAIT_S = 30.0  # the longest either side waits for the other before going on alone


def run_extras(out: Path, sequence, progress: Progress) -> list[dict]:
    """Every installed integration's demo step on ``sequence``, in this process."""
    return plugins.load().hook.run_demo_extras(out=out, sequence=sequence, progress=progress)


def run_alongside(out: Path, sequence: SimSequence, steps: Callable[[object], None], progress: Progress,
                  beside: bool | None = None) -> list[dict]:
    """The caller's ``steps(frames)`` (reading the drive's frames from ``frames``) and the extras:
    ``beside`` them in a second process, or after them in this one (None: where ``can_run_beside``).
    Returns the extras' summaries."""
    if not (can_run_beside() if beside is None else beside):
        steps(sequence)
        return run_extras(out, sequence, progress)
    background = ExtrasBeside(out, sequence, progress)
    try:
        with one_thread_each():
            steps(background.feed)  # the steps render the frames the extras then read
        return background.results()
    except BaseException:
        background.cancel()
        raise


def can_run_beside() -> bool:
    """Two free cores, and every ``run_demo_extras`` implementation comes from an installed entry point."""
    pm = plugins.load()
    impls = pm.hook.run_demo_extras.get_hookimpls()
    installed = {id(plugin) for plugin, _ in pm.list_plugin_distinfo()}
    return bool(impls) and _cores() >= 2 and all(id(i.plugin) in installed for i in impls)


def _cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class ExtrasBeside:
    """The extras running in a spawned process from construction on; ``results`` waits for them.
    ``feed`` sends them the frames this process renders."""

    def __init__(self, out: Path, sequence: SimSequence, progress: Progress) -> None:
        import multiprocessing

        context = multiprocessing.get_context("spawn")  # no fork of a process that holds threads
        self._messages = context.Queue()
        frames = context.Queue(FEED_FRAMES)
        frames.cancel_join_thread()  # frames still on their way when the extras stop are not waited for
        self._process = context.Process(target=_worker, args=(Path(out), sequence, self._messages, frames),
                                        name="loopclosure-demo-extras", daemon=True)
        self._process.start()
        self.feed = SensorFeed(sequence, frames, self._process.is_alive)
        self._outcome: tuple | None = None
        self._relay = threading.Thread(target=self._relay_messages, args=(progress,), daemon=True)
        self._relay.start()

    def results(self) -> list[dict]:
        """The extras' summaries; their exception, re-raised here, if one failed."""
        self.feed.close()
        self._relay.join()
        self._process.join()
        kind, payload = self._outcome
        if kind == "done":
            return payload
        if isinstance(payload, BaseException):
            raise payload
        raise PluginError(f"demo extras: {payload}")

    def cancel(self) -> None:
        """Stop the extras (the caller failed or was interrupted); what they wrote stays partial."""
        if self._process.is_alive():
            self._process.terminate()
        self._process.join()

    def _relay_messages(self, progress: Progress) -> None:
        while True:
            try:
                message = self._messages.get(timeout=0.5)
            except queue.Empty:
                if self._process.is_alive():
                    continue
                try:  # its last message may still be on its way
                    message = self._messages.get(timeout=1.0)
                except queue.Empty:
                    self._outcome = ("error", f"their process stopped with exit code {self._process.exitcode}")
                    return
            if message[0] == "progress":
                progress(*message[1:])
                continue
            self._outcome = message
            return


class SensorFeed:
    """This side of the feed: a frame source over ``sequence`` for the detection that also sends
    each frame's image and scan to the extras, in order, while they keep up."""

    def __init__(self, sequence: SimSequence, frames, receiver_alive) -> None:
        self.sequence = sequence
        self.fps = sequence.fps
        self._frames = frames
        self._receiver_alive = receiver_alive
        self._open = True

    def __len__(self) -> int:
        return len(self.sequence)

    def __getitem__(self, i: int):
        if not 0 <= i < len(self.sequence):
            raise IndexError(i)
        image = self.sequence.image(i)
        if self._open:
            self._send(("frame", i, image, self.sequence.scan(i)))
        return self.sequence.frame(i, image)

    def close(self) -> None:
        """No more frames (the detection is done, or failed): the extras render the rest."""
        if self._open:
            self._send(("end",))
            self._open = False

    def _send(self, message: tuple) -> None:
        waited = 0.0
        while self._receiver_alive() and waited < FEED_WAIT_S:
            try:
                self._frames.put(message, timeout=1.0)
                return
            except queue.Full:
                waited += 1.0
        self._open = False  # they stopped reading: they render their own frames


class FedSequence(SimSequence):
    """The extras' side: the demo's drive whose images and scans come from the feed as the demo's
    detection renders them, in frame order; a frame that did not come (read out of order, or
    after the feed ended) is rendered here, the same as it would have been."""

    @classmethod
    def receiving(cls, sequence: SimSequence, frames) -> "FedSequence":
        fed = cls.__new__(cls)
        fed.__dict__.update(sequence.__dict__)
        fed._frames, fed._received, fed._newest, fed._ended = frames, {}, -1, False
        return fed

    def image(self, i: int, color: bool = False):
        received = None if color else self._take("image", i)
        return received if received is not None else super().image(i, color)

    def scan(self, i: int):
        received = self._take("scan", i)
        return received if received is not None else super().scan(i)

    def _take(self, kind: str, i: int):
        while (kind, i) not in self._received and not self._ended and self._newest < i:
            try:
                message = self._frames.get(timeout=FEED_WAIT_S)
            except queue.Empty:
                message = ("end",)
            if message[0] == "end":
                self._ended = True
                break
            _, j, image, scan = message
            self._newest = j
            self._received[("image", j)], self._received[("scan", j)] = image, scan
        for key in [k for k in self._received if k[1] < i]:  # behind frame i: a pass in order is past them
            del self._received[key]
        return self._received.pop((kind, i), None)


@contextmanager
def one_thread_each():
    """OpenCV's, OpenMP's and BLAS's thread pools at one thread: each process has a core of its own,
    and a pool's second thread would only take the other process's."""
    import cv2
    from threadpoolctl import threadpool_limits

    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with threadpool_limits(1):
            yield
    finally:
        cv2.setNumThreads(before)


def _worker(out: Path, sequence: SimSequence, messages, frames) -> None:
    def progress(task: str, done: int, total: int, info: str = "") -> None:
        messages.put(("progress", task, done, total, info))

    try:
        with one_thread_each():
            messages.put(("done", run_extras(out, FedSequence.receiving(sequence, frames), progress)))
    except BaseException as exc:  # sent back whole where it pickles, else as its message
        try:
            pickle.dumps(exc)
            messages.put(("error", exc))
        except Exception:
            messages.put(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
