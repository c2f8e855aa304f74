"""Imported by the worker pool's fork server, first of all it imports (and by nothing else):
the server dies with the process that started it.

Without this, a ``kill -9`` of the runner would leave its workers training: each worker is
set to die with its parent (:func:`gppo.study.workers.init_worker`), but a forked worker's
parent is the fork server, and the server only exits once every holder of its "parent alive"
pipe is gone, which includes the workers themselves. Asking the kernel to SIGKILL the server
when the runner dies breaks that circle (the workers then die with the server). It also means
a runner that stops early (a study refused after the server was started) does not leave the
server holding the runner's output open while it finishes importing.

The kernel only does this on Linux. Elsewhere, the server exits once its workers have. It
lives at the top of the package, not in :mod:`gppo.study`, because importing that package
imports torch: the server is to be tied to its parent before it spends seconds importing.
"""

from __future__ import annotations

from gppo.study.parent_death import die_with_parent

die_with_parent()
