"""The refinement rounds' level-set segmenters in worker processes.

The Fig. 5 rounds (:mod:`.inframe`) segment every camera again with the model at the current
estimate: eight segmentations per frame, plus each segmenter's deferred state update, in the
tracker's own process.  On threads they share the GIL with each other and with the
registration, which is single-threaded Python around compiled kernels: a round's four
segmentations take 22-25 ms each on two threads against 13-15 ms one at a time (README,
Speed), and the updates that run on beside the registration slow it down.  Here each camera's
:class:`~clothmocap_segmentation.levelset.Segmenter` lives in one of a few worker processes
(each camera always in the same one: the segmenter's warm start and background model are its
state), so the segmentations of a round run side by side on the cores and their updates
never take the tracker's GIL.  A worker holds its segmenters' deferred updates
(``Segmenter.hold_updates``) until it has answered every request waiting for it, so that a
round's second segmentation in a worker does not share that worker's GIL and core with the
first one's update; the updates then run beside the tracker's next registration.

The images, shape priors and silhouettes pass through one shared memory file per worker
(``memfd``: anonymous, freed with the last process that maps it); the pipe carries only small
requests and replies.  A worker runs exactly the code the threads run, on copies of the same
arrays, so its silhouettes are the same bit for bit.

Pure module (no rclpy).  Linux only (``os.memfd_create``); :func:`available` tells.
"""

import mmap
import os
import pickle
import signal
import socket
import subprocess
import sys
import traceback
from multiprocessing.connection import Connection

import numpy as np


def available():
    """Whether worker processes can be used here (Linux's ``memfd_create``)."""
    return hasattr(os, 'memfd_create')


class WorkerError(RuntimeError):
    """A worker process failed (died, or raised something other than ValueError)."""


class _Slots:
    """The shared memory of one worker: per camera an image, a prior and a mask slot.

    Parameters
    ----------
    buf : mmap.mmap
    cameras : list of (str, int, int)
        Camera name, width, height, in the worker's order.
    """

    def __init__(self, buf, cameras):
        self.image, self.prior, self.mask = {}, {}, {}
        off = 0
        for name, w, h in cameras:
            self.image[name] = np.ndarray((h, w, 3), np.uint8, buf, off)
            off += h * w * 3
            self.prior[name] = np.ndarray((h, w), np.uint8, buf, off)
            off += h * w
            self.mask[name] = np.ndarray((h, w), np.uint8, buf, off)
            off += h * w

    @staticmethod
    def size(cameras):
        return sum(5 * w * h for _, w, h in cameras)


def _fits(array, slot):
    """Whether ``array`` can travel in ``slot`` ((h, w, 3) uint8) without conversion."""
    return (isinstance(array, np.ndarray) and array.dtype == np.uint8
            and array.shape[:2] == slot.shape[:2]
            and (array.ndim == 2 or (array.ndim == 3 and array.shape[2] == 3)))


class _Worker:
    """One worker process and the parent's end of its pipe and shared memory."""

    def __init__(self, index, cameras, params):
        self.cameras = list(cameras)
        size = max(_Slots.size(self.cameras), 1)
        fd = os.memfd_create(f'clothmocap-refine-{index}', os.MFD_CLOEXEC)
        try:
            os.ftruncate(fd, size)
            self.buf = mmap.mmap(fd, size)
            parent, child = socket.socketpair()
            try:
                env = dict(os.environ, OPENBLAS_NUM_THREADS=os.environ.get(
                    'OPENBLAS_NUM_THREADS', '1'))
                self.proc = subprocess.Popen(
                    [sys.executable, '-m', 'clothmocap_tracker.segprocs', str(child.fileno()),
                     str(fd)], pass_fds=(child.fileno(), fd), env=env,
                    stdin=subprocess.DEVNULL)
            finally:
                child.close()
        finally:
            os.close(fd)
        self.conn = Connection(parent.detach())
        self.slots = _Slots(self.buf, self.cameras)
        self.conn.send(('init', self.cameras, params))
        self.sent = 0          # requests sent
        self.received = 0      # replies received
        self.replies = {}      # request number -> reply, received ahead of its turn
        self.image_of = {}     # camera name -> the image object in its slot (identity)
        self.version = {}      # camera name -> version of the image in its slot
        self.last_request = {}  # camera name -> number of the last request for it

    def request(self, msg):
        """Send ``msg``; return its request number (for :meth:`reply`)."""
        if msg[0] in ('segment', 'data_term'):
            self.last_request[msg[1]] = self.sent + 1
        try:
            self.conn.send(msg)
        except OSError as err:
            raise self._failed(err) from err
        self.sent += 1
        return self.sent

    def _receive_through(self, number):
        """Receive replies (kept for :meth:`reply`) until request ``number``'s has come."""
        while self.received < number:
            try:
                msg = self.conn.recv()
            except (EOFError, OSError) as err:
                raise self._failed(err) from err
            self.received += 1
            self.replies[self.received] = msg
        # Replies nobody asked for (a frame abandoned by an exception) are not kept forever.
        for stale in [k for k in self.replies if k < self.sent - 64]:
            del self.replies[stale]

    def _failed(self, err):
        try:
            code = self.proc.wait(0.5)
        except subprocess.TimeoutExpired:
            return WorkerError(f'refinement segmenter process {self.proc.pid}: {err!r}')
        return WorkerError(f'refinement segmenter process {self.proc.pid} ended (exit status '
                           f'{code})')

    def settle(self, name):
        """Wait until no request for camera ``name`` is in flight (before writing its slots)."""
        self._receive_through(self.last_request.get(name, 0))

    def reply(self, number):
        """Return the reply to request ``number`` (replies come in request order)."""
        self._receive_through(number)
        return self.replies.pop(number)

    def image_ref(self, name, image):
        """Return how request for camera ``name`` refers to ``image`` (written if new)."""
        if self.image_of.get(name) is image:
            return ('slot', self.version[name], image.ndim)
        if not _fits(image, self.slots.image[name]):
            self.image_of.pop(name, None)
            return ('array', image)             # the worker's validation will say why
        self.settle(name)
        slot = self.slots.image[name]
        if image.ndim == 2:
            slot[:, :, 0] = image
        else:
            slot[...] = image
        self.image_of[name] = image
        self.version[name] = self.version.get(name, 0) + 1
        return ('slot', self.version[name], image.ndim)

    def close(self, timeout=2.0):
        try:
            self.conn.send(('close',))
        except OSError:
            pass
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.conn.close()
        self.slots = None       # its views of the buffer first
        try:
            self.buf.close()
        except BufferError:
            pass                # a view of it is still alive; freed with the process


class SegmenterProcesses:
    """Per-camera level-set segmenters, each in one of ``processes`` worker processes.

    Parameters
    ----------
    cameras : list of (str, int, int)
        Camera name, image width and height.
    params : clothmocap_segmentation.levelset.LevelSetParams
    processes : int
        Worker processes; cameras are dealt to them in turn (camera k to worker k mod n).
    """

    def __init__(self, cameras, params, processes=2):
        cameras = [(str(n), int(w), int(h)) for n, w, h in cameras]
        n = max(1, min(int(processes), len(cameras)))
        self.params = params
        self.workers = []
        self.worker_of = {}
        try:
            for k in range(n):
                mine = cameras[k::n]
                worker = _Worker(k, mine, params)
                self.workers.append(worker)
                for name, _, _ in mine:
                    self.worker_of[name] = worker
        except Exception:
            self.close()
            raise

    def new_frame(self):
        """Forget which image objects are in the slots: the next requests write them again.

        Within a frame an image is written once and then referred to by identity; a caller
        that refills one buffer frame after frame must call this between frames (the in-frame
        loop does at every frame).
        """
        for w in self.workers:
            w.image_of.clear()

    def segment(self, jobs):
        """Segment ``(name, image, prior)`` jobs side by side.

        Parameters
        ----------
        jobs : list of (str, ndarray, ndarray or None)
            Camera name, its (h, w, 3) RGB or (h, w) mono uint8 image and the (h, w) uint8
            shape prior.  A camera appears at most once.

        Returns
        -------
        list of (h, w) uint8 mask or None
            In the jobs' order; None where the segmenter rejected its input (ValueError, as
            :meth:`Segmenter.segment` raises it).
        """
        pending = []
        for name, image, prior in jobs:
            w = self.worker_of[name]
            ref = w.image_ref(name, image)
            if (isinstance(prior, np.ndarray) and prior.dtype in (np.uint8, np.bool_)
                    and prior.shape == w.slots.prior[name].shape):
                w.settle(name)
                w.slots.prior[name][...] = prior        # bool -> 0 / 1: non-zero = person
                pref = ('slot',)
            else:
                pref = None if prior is None else ('array', prior)
            pending.append((w, name, w.request(('segment', name, ref, pref))))
        out = []
        for w, name, number in pending:
            status, value = w.reply(number)
            if status == 'ok':
                out.append(w.slots.mask[name].copy())
            elif status == 'value':
                out.append(None)
            else:
                raise WorkerError(f'refinement segmenter of {name}: {value}')
        return out

    def submit_data_terms(self, images, step):
        """Ask for every camera's :meth:`Segmenter.data_term`; return a function giving them.

        Parameters
        ----------
        images : dict
            Camera name -> (h, w, 3) RGB or (h, w) mono uint8 image, or None.
        step : int

        Returns
        -------
        callable
            ``result()`` -> dict camera name -> (h', w') float32 map, for the cameras with a
            valid image and densities.
        """
        pending = []
        for name, image in images.items():
            if image is None or name not in self.worker_of:
                continue
            w = self.worker_of[name]
            ref = w.image_ref(name, image)
            pending.append((w, name, w.request(('data_term', name, ref, int(step)))))

        def result():
            out = {}
            for w, name, number in pending:
                status, value = w.reply(number)
                if status == 'ok':
                    if value is not None:
                        out[name] = value
                elif status != 'value':
                    raise WorkerError(f'refinement segmenter of {name}: {value}')
            return out
        return result

    def close(self):
        """Stop the worker processes."""
        for w in self.workers:
            w.close()
        self.workers = []
        self.worker_of = {}


def _image(ref, slot, cache, name):
    """The worker's side of :meth:`_Worker.image_ref`."""
    if ref[0] == 'array':
        return ref[1]
    _, version, ndim = ref
    hit = cache.get(name)
    if hit is None or hit[0] != version:
        arr = slot[:, :, 0].copy() if ndim == 2 else slot.copy()
        hit = cache[name] = (version, arr)
    return hit[1]


def serve(conn, buf):
    """The worker: answer requests on ``conn`` until it closes (or says so)."""
    from clothmocap_segmentation.levelset import Segmenter
    kind, cameras, params = conn.recv()
    if kind != 'init':
        raise RuntimeError(f'segprocs worker: expected init, got {kind!r}')
    slots = _Slots(buf, cameras)
    segs = {name: Segmenter(w, h, params) for name, w, h in cameras}
    for seg in segs.values():
        seg.hold_updates = True     # started once this worker's requests are answered
    cache = {}
    while True:
        try:
            if not conn.poll():
                for seg in segs.values():
                    seg.release_update()
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg[0] == 'close':
            return
        try:
            if msg[0] == 'segment':
                _, name, ref, pref = msg
                image = _image(ref, slots.image[name], cache, name)
                prior = (None if pref is None else
                         slots.prior[name].copy() if pref[0] == 'slot' else pref[1])
                slots.mask[name][...] = segs[name].segment(image, prior)
                reply = ('ok', None)
            elif msg[0] == 'data_term':
                _, name, ref, step = msg
                image = _image(ref, slots.image[name], cache, name)
                reply = ('ok', segs[name].data_term(image, step))
            else:
                reply = ('error', f'unknown request {msg[0]!r}')
        except ValueError as err:
            reply = ('value', str(err))
        except Exception:
            reply = ('error', traceback.format_exc(limit=5))
        try:
            conn.send(reply)
        except (OSError, pickle.PicklingError):
            return


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    signal.signal(signal.SIGINT, signal.SIG_IGN)     # the parent decides when to stop
    conn_fd, mem_fd = int(argv[0]), int(argv[1])
    size = os.fstat(mem_fd).st_size
    buf = mmap.mmap(mem_fd, size)
    os.close(mem_fd)
    serve(Connection(conn_fd), buf)
    os._exit(0)     # segmenter threads (deferred updates) need no teardown


if __name__ == '__main__':
    main()
