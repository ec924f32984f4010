"""One solve of a net at a time: a second thread's concurrent solve of the same net is refused.

A solve writes pandapower's private keys and result tables of the net it is given; two threads
doing so at once leave the net broken. :func:`exclusive` marks a net as being solved for the
duration of a call (re-entrant within one thread) and raises :class:`NetInUseError` in any
other thread that tries to solve it meanwhile, before that call touches anything.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

from pandapower.auxiliary import pandapowerNet

from pp_islanded.exceptions import NetInUseError

_LOCK = threading.Lock()
#: id(net) -> the ident of the thread solving it.
_OWNERS: dict[int, int] = {}


@contextmanager
def exclusive(net: pandapowerNet, what: str = "runpp_droop") -> Iterator[None]:
    """Hold ``net`` for the calling thread while the ``with`` block runs.

    Args:
        net: the net about to be solved or converted.
        what: the caller's name, for the message.

    Raises:
        NetInUseError: another thread is solving ``net`` right now.
    """
    key, me = id(net), threading.get_ident()
    with _LOCK:
        owner = _OWNERS.get(key)
        if owner is not None and owner != me:
            raise NetInUseError(
                f"{what}: this net is being solved by another thread right now; a net "
                f"belongs to one thread at a time: give each thread its own copy "
                f"(copy.deepcopy(net)) or solve many steps with run_batch(net, profiles, "
                f"client=...)"
            )
        first = owner is None
        if first:
            _OWNERS[key] = me
    try:
        yield
    finally:
        if first:
            with _LOCK:
                del _OWNERS[key]
