"""The helper process that renders the right camera (``StereoArmWorld(parallel=True)``): both sides of it.

:class:`RenderWorker` (the world's side) starts ``python -m sim_bridge._render_worker FD SHM_NAME``:
a plain subprocess (not multiprocessing's spawn) so that the parent's ``__main__`` is never
re-imported. :func:`main` (the helper's side) reads the pickled scene from the connection on file
descriptor FD, builds the same robot, markers and rig in its own PyBullet client, then serves
``(q, obstacle specs or None)`` requests: it renders the right image into the shared memory
SHM_NAME and answers ``('ok', None)`` (``('error', text)`` on failure). It exits on ``None`` or when
the connection closes, so it cannot outlive its parent.
"""
from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
from multiprocessing import resource_tracker, shared_memory
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

__all__ = ['RenderWorker', 'main']

_TIMEOUT = 60.0  # s: the helper builds a world on start (meshes can take a while)


class RenderWorker:
    """The world's handle on the helper process rendering the right camera of ``scene``."""

    def __init__(self, scene):
        w, h = scene.rig.width, scene.rig.height
        self._shape = (h, w, 3)
        self._shm = shared_memory.SharedMemory(create=True, size=h * w * 3)
        parent, child = socket.socketpair()
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parent.parent)
        env['PYTHONPATH'] = root + os.pathsep + env.get('PYTHONPATH', '')
        self._proc = subprocess.Popen(
            [sys.executable, '-m', 'sim_bridge._render_worker', str(child.fileno()), self._shm.name],
            pass_fds=(child.fileno(),), env=env, stdin=subprocess.DEVNULL, start_new_session=True)
        child.close()
        self._conn = Connection(parent.detach())
        self._conn.send(scene)
        self._ready = False
        self._version = 0

    def _expect(self, what):
        try:
            if not self._conn.poll(_TIMEOUT):
                raise RuntimeError(f'render helper did not answer ({what}) within {_TIMEOUT:g} s')
            status, detail = self._conn.recv()
        except (EOFError, OSError) as exc:
            raise RuntimeError(f'render helper exited ({what}): {exc!r}') from None
        if status == 'error':
            raise RuntimeError(f'render helper failed: {detail}')
        return status

    def request(self, q, obstacles=None, version=0):
        """Ask for the right image at ``q``; ``obstacles`` (specs) are sent only when ``version`` changed."""
        if not self._ready:
            self._expect('start')
            self._ready = True
        if version != self._version:
            self._conn.send((np.asarray(q, dtype=float), obstacles))
            self._version = version
        else:
            self._conn.send((np.asarray(q, dtype=float), None))

    def result(self) -> np.ndarray:
        """The right image (H, W, 3) uint8 of the last request."""
        self._expect('render')
        return np.ndarray(self._shape, dtype=np.uint8, buffer=self._shm.buf).copy()

    def close(self):
        """Ask the helper to exit (kill it after 5 s) and free the shared memory."""
        with contextlib.suppress(OSError, ValueError):
            self._conn.send(None)
        try:
            self._proc.wait(5.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(5.0)
        with contextlib.suppress(OSError):
            self._conn.close()
        with contextlib.suppress(FileNotFoundError, OSError):
            self._shm.close()
            self._shm.unlink()


def _serve(conn, out):
    import pybullet as pb

    from sim_bridge.obstacles import Obstacles
    from sim_bridge.rendering import StereoRenderer, rgb_of
    from sim_bridge.rig import stereo_cameras
    from sim_bridge.robot_body import RobotBody

    scene = conn.recv()
    client = pb.connect(pb.DIRECT)
    try:
        body, obstacles = RobotBody(client, scene), Obstacles(client)
        renderer = StereoRenderer(client, stereo_cameras(scene.rig), scene.lighting)
        w, h = renderer.cameras[1].width, renderer.cameras[1].height
        image = np.ndarray((h, w, 3), dtype=np.uint8, buffer=out.buf)
        conn.send(('ready', None))
        while True:
            msg = conn.recv()
            if msg is None:
                break
            try:
                q, specs = msg
                if specs is not None:
                    obstacles.mirror(specs)
                body.show(q)
                image[...] = rgb_of(renderer.camera(1))
                conn.send(('ok', None))
            except Exception as exc:  # noqa: BLE001 - report to the parent and keep serving
                conn.send(('error', repr(exc)))
        del image
    finally:
        with contextlib.suppress(Exception):
            pb.disconnect(physicsClientId=client)


def main(argv=None) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when this process ends
    argv = sys.argv[1:] if argv is None else argv
    conn = Connection(int(argv[0]))
    shm = shared_memory.SharedMemory(name=argv[1])
    with contextlib.suppress(Exception):
        resource_tracker.unregister(shm._name, 'shared_memory')
    try:
        _serve(conn, shm)
    except (EOFError, OSError, KeyboardInterrupt):
        pass
    except Exception as exc:  # noqa: BLE001 - the parent raises it as RuntimeError
        with contextlib.suppress(OSError):
            conn.send(('error', repr(exc)))
    finally:
        with contextlib.suppress(BufferError):  # an image view still alive after an error
            shm.close()
    return 0


if __name__ == '__main__':
    sys.exit(main())
