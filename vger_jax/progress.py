"""Progress from inside compiled loops, and the terminal bar that shows it.

A stage function takes ``progress_fn`` (None, or a callable ``progress_fn(done, total)``;
``progress_fn(done, total, scalars)`` where scalars are reported too) and never draws
anything itself. Inside a jitted ``lax.scan`` the call reaches the host through
``jax.debug.callback``:

* ``scan(f, init, xs, progress_fn=..., every=N)`` is ``lax.scan`` that reports every N steps,
  the last report after the last step (at steps total − k·N). It runs chunks of N steps (an
  inner scan of the untouched step) in an outer scan that reports after each chunk, and
  counts chunks with its own ``jnp.arange`` — a constant, so under ``vmap`` the counter is
  not batched and the host hears one call per report, not one per batch element. With
  ``progress_fn=None`` it *is* ``lax.scan``: no callback is traced.
* ``report(progress_fn, done, total, every=N)`` is the same call for a loop written by hand;
  ``done`` must be unbatched (a scan index, not a value of the carry) for one call per step.

Under ``grad`` the callback runs in the forward pass only. A step may be reported more than
once: under ``jax.checkpoint`` the forward pass is recomputed, and a computation sharded over
several devices calls back from each of them; ``ProgressBar`` shows the largest ``done`` it
has seen, so repeats do not move it. Callbacks are unordered by default (ordered effects are
refused by some multi-device programs); ``ordered=True`` makes them follow program order.

``ProgressBar`` (the faces layer's adapter): a tqdm bar that is quiet when stderr is not a
terminal (tqdm's ``disable=None``), and forwards scalars to a TensorBoard-style writer (any
object with ``add_scalar(tag, value, step)``, e.g. ``vger_jax.tracking.tensorboard_writer``).
tqdm is imported when a bar is made, so this module stays light. ``progress_bar(desc, enabled=...)``
gives None instead of a bar that would draw nothing (not a terminal, or the CLI's -q): the
commands pass that, so a quiet run compiles the program without progress and pays nothing.

Cost (experiments/bench_progress.py, bench_arm_progress.py; BENCHMARKS.md, progress overhead):
a report is one synchronous host round trip, 0.3 to 1.3 ms of CPU on the 2-core dev machine
(more for a loop with a larger working set: it has to come back into the caches), so a loop
reports about ``DEFAULT_UPDATES`` times whatever its length: about 1-3 % of a 0.4 s (CPU) rollout,
more of a shorter loop. The chunked loop without the callback costs nothing measurable.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

ProgressFn = Callable[..., None]  # progress_fn(done: int, total: int[, scalars: dict[str, float]])

# Reports per loop when ``every`` is not given: enough for a bar to move smoothly; each report
# is a host round trip (0.3-1.3 ms of CPU on the 2-core dev machine, experiments/bench_progress.py).
DEFAULT_UPDATES = 20


def _ints(values) -> list[int]:
    """A callback's operand (a CPU jax.Array) as Python ints, through one NumPy view: iterating
    the jax.Array itself dispatches an indexing op per element (~200 us of CPU each on the dev
    machine, over half the cost of a report; experiments/bench_progress.py)."""
    return np.asarray(values).reshape(-1).tolist()


def default_every(total: int, updates: int = DEFAULT_UPDATES) -> int:
    """Steps between reports so that a loop of ``total`` steps reports about ``updates`` times."""
    return max(1, int(total) // max(1, int(updates)))


def _check(total: int, every: int | None) -> int:
    if not isinstance(total, int) or isinstance(total, bool) or total < 0:
        raise ValueError(f"progress: total must be an int >= 0 (a static step count), got {total!r}")
    every = default_every(total) if every is None else every
    if not isinstance(every, int) or isinstance(every, bool) or every < 1:
        raise ValueError(f"progress: every must be an int >= 1, got {every!r}")
    return every


def _host_call(progress_fn: ProgressFn, total: int, with_scalars: bool):
    def call(done, scalars=None):
        done = _ints(done)[0]
        if with_scalars:
            progress_fn(done, total, {k: float(np.asarray(v)) for k, v in scalars.items()})  # pyright: ignore[reportOptionalMemberAccess]  (with_scalars: the callback passes them)
        else:
            progress_fn(done, total)

    return call


def report(
    progress_fn: ProgressFn | None,
    done,
    total: int,
    *,
    every: int | None = None,
    scalars: Mapping[str, Any] | None = None,
    ordered: bool = False,
) -> None:
    """Inside traced code: calls ``progress_fn(done, total)`` on the host when ``done`` is a
    multiple of ``every`` or equals ``total``.

    done: () int, steps completed (1 .. total); keep it unbatched under vmap (see the module
    docstring). total: the loop's static length. every: steps between calls (default: about
    ``DEFAULT_UPDATES`` calls per loop). scalars: {name: () array} passed as a third argument
    ``progress_fn(done, total, {name: float})``. progress_fn None: nothing is traced.
    """
    if progress_fn is None:
        return
    import jax
    import jax.numpy as jnp

    every = _check(total, every)
    call = _host_call(progress_fn, total, scalars is not None)
    done = jnp.asarray(done)
    operands = (done,) if scalars is None else (done, dict(scalars))
    due = (done % every == 0) | (done == total)
    jax.lax.cond(due, lambda *ops: jax.debug.callback(call, *ops, ordered=ordered), lambda *ops: None, *operands)


def scan(
    f: Callable,
    init,
    xs=None,
    length: int | None = None,
    *,
    progress_fn: ProgressFn | None = None,
    every: int | None = None,
    ordered: bool = False,
    reverse: bool = False,
    **scan_kwargs,
):
    """``jax.lax.scan(f, init, xs, length, reverse=reverse, **scan_kwargs)`` that reports its
    progress.

    After steps i = total − k·every (k = ..., 1, 0; counted in the order the steps run),
    ``progress_fn(i, total)`` is called on the host: every ``every`` steps, the last after
    the last step. With
    ``progress_fn=None`` this is ``lax.scan`` itself (the same jaxpr). Works under jit, vmap
    (one call per report) and grad (forward pass). scan_kwargs: e.g. ``unroll``.

    The loop runs as chunks of ``every`` steps (an inner ``lax.scan``, the step function
    untouched) inside an outer scan that reports after each chunk, so the per-step program is
    that of the plain scan; where ``every`` does not divide the length, the first chunk is
    shorter (so the last report is the outer loop's last: callbacks are unordered).
    """
    import jax
    import jax.numpy as jnp

    if progress_fn is None:
        return jax.lax.scan(f, init, xs, length, reverse=reverse, **scan_kwargs)
    leaves = jax.tree.leaves(xs)
    n = int(leaves[0].shape[0]) if leaves else length
    if n is None:
        raise ValueError("progress scan: give xs or length")
    n = int(n)
    every = _check(n, every)
    if reverse:  # the same steps in the order they run; outputs back in xs order
        flip = lambda t: jax.tree.map(lambda a: jnp.flip(a, 0), t)
        carry, ys = scan(f, init, flip(xs), n, progress_fn=progress_fn, every=every, ordered=ordered, **scan_kwargs)
        return carry, flip(ys)
    return _chunked_scan(f, init, xs, n, every, lambda done: _emit(progress_fn, done, n, ordered), scan_kwargs)


def _chunked_scan(f: Callable, init, xs, n: int, every: int, emit: Callable, scan_kwargs: dict):
    """The loop of ``scan``: a head of ``n % every`` steps, then chunks of ``every`` steps with
    ``emit(done)`` (a traced, unbatched int32) after each; ``emit(n)`` after a lone head."""
    import jax
    import jax.numpy as jnp

    n_chunks, head = divmod(n, every)
    take = lambda t, lo, hi: jax.tree.map(lambda a: a[lo:hi], t)
    carry, pieces = init, []
    if head:
        carry, ys_head = jax.lax.scan(f, carry, take(xs, 0, head), head, **scan_kwargs)
        pieces.append(ys_head)
        if not n_chunks:
            emit(jnp.asarray(n, jnp.int32))
    if n_chunks:
        chunked = jax.tree.map(lambda a: a[head:].reshape((n_chunks, every) + a.shape[1:]), xs)

        def outer(carry, inputs):
            i, x = inputs
            carry, ys = jax.lax.scan(f, carry, x, every, **scan_kwargs)
            emit(head + (i + 1) * every)
            return carry, ys

        # The chunk counter is created here, a constant: never batched, so vmap does not
        # multiply the calls.
        carry, ys = jax.lax.scan(outer, carry, (jnp.arange(n_chunks, dtype=jnp.int32), chunked), n_chunks)
        pieces.append(jax.tree.map(lambda a: a.reshape((n_chunks * every,) + a.shape[2:]), ys))
    if len(pieces) == 1:
        return carry, pieces[0]
    return carry, jax.tree.map(lambda *a: jnp.concatenate(a, 0), *pieces)


class HookRegistry:
    """Host side of progress hooks that must not be part of a jitted function's cache key.

    ``token = HOOKS.register(progress_fn, total)`` gives an int; the compiled program takes
    the token as a traced int32 argument and calls back ``HOOKS.dispatch`` with
    (token, done) (``token_scan``), so a new ``progress_fn`` reuses the compiled program.
    ``release(token)`` once the result is ready. Thread-safe.
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._entries: dict[int, tuple[ProgressFn, int]] = {}
        self._next = 1

    def register(self, progress_fn: ProgressFn, total: int) -> int:
        with self._lock:
            token = self._next
            self._next = self._next % (2**31 - 2) + 1
            self._entries[token] = (progress_fn, int(total))
            return token

    def release(self, token: int) -> None:
        with self._lock:
            self._entries.pop(int(token), None)

    def dispatch(self, packed) -> None:
        token, done = _ints(packed)
        with self._lock:
            entry = self._entries.get(token)
        if entry is not None:
            entry[0](done, entry[1])

    def __len__(self) -> int:
        return len(self._entries)


HOOKS = HookRegistry()


def _dispatch(packed) -> None:
    HOOKS.dispatch(packed)


def token_scan(f: Callable, init, xs=None, length: int | None = None, *, token=None, every: int = 0, **scan_kwargs):
    """``scan`` whose reports go to the hook registered under ``token`` (a traced int32 from
    ``HOOKS.register``): one callback per report carrying (token, done). every = 0 or token
    None: ``lax.scan`` itself, no callback traced. For jitted functions that take the token
    as an argument, so the hook is not a static argument (no recompilation per hook)."""
    import jax
    import jax.numpy as jnp

    if token is None or not every:
        return jax.lax.scan(f, init, xs, length, **scan_kwargs)
    leaves = jax.tree.leaves(xs)
    n = int(leaves[0].shape[0]) if leaves else int(length)  # pyright: ignore[reportArgumentType]  (lax.scan needs length without xs)
    every = min(_check(n, every), max(n, 1))
    token = jnp.asarray(token, jnp.int32)
    emit = lambda done: jax.debug.callback(_dispatch, jnp.stack([token, jnp.asarray(done, jnp.int32)]))
    return _chunked_scan(f, init, xs, n, every, emit, scan_kwargs)


def _emit(progress_fn: ProgressFn, done, total: int, ordered: bool) -> None:
    import jax

    jax.debug.callback(_host_call(progress_fn, total, False), done, ordered=ordered)


def combine(*fns: ProgressFn | None) -> ProgressFn | None:
    """One progress_fn calling each of ``fns`` (Nones dropped); None when none is left.
    Scalars reach those that take three arguments; a two-argument callable gets (done, total)."""
    fns = tuple(f for f in fns if f is not None)
    if not fns:
        return None
    if len(fns) == 1:
        return fns[0]

    def both(done: int, total: int, scalars: Mapping[str, float] | None = None) -> None:
        for fn in fns:
            _call(fn, done, total, scalars)

    return both


def _call(fn: ProgressFn, done: int, total: int, scalars) -> None:
    if scalars is None:
        fn(done, total)
        return
    try:
        import inspect

        params = inspect.signature(fn).parameters.values()
        takes_three = (
            any(p.kind == p.VAR_POSITIONAL for p in params)
            or sum(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) for p in params) >= 3
        )
    except (TypeError, ValueError):
        takes_three = True
    if takes_three:
        fn(done, total, scalars)
    else:
        fn(done, total)


class ProgressBar:
    """A ``progress_fn`` drawing a tqdm bar: ``bar(done, total)`` or ``bar(done, total, scalars)``.

    desc, unit: the bar's label and unit. disable: None (default) hides the bar when stderr
    is not a terminal, as tqdm's ``disable=None``; True/False force it. writer: an object with
    ``add_scalar(tag, value, step)`` (tensorboardX or torch ``SummaryWriter``, or
    ``vger_jax.tracking.tensorboard_writer(logdir)``): each reported scalar goes there as
    ``{tag_prefix}{name}`` at step ``done``. postfix: scalars shown on the bar (names; None: all).

    ``done`` only moves the bar forward (a repeated or older report is ignored); the bar
    closes when ``done`` reaches ``total`` or on ``close()``; ``reset()`` starts it over (a new
    loop). Thread-safe: callbacks may arrive from XLA's threads. Usable as a context manager.
    """

    def __init__(
        self,
        desc: str = "",
        *,
        unit: str = "step",
        total: int | None = None,
        disable: bool | None = None,
        writer: Any = None,
        tag_prefix: str = "",
        postfix: tuple[str, ...] | None = None,
        leave: bool = True,
        file=None,
    ):
        self.desc, self.unit, self.total = desc, unit, total
        self.disable, self.leave, self.file = disable, leave, file
        self.writer, self.tag_prefix, self.postfix = writer, tag_prefix, postfix
        self.done = 0
        self._bar = None
        self._closed = False
        self._lock = threading.Lock()

    def _make(self, total: int):
        from tqdm.auto import tqdm

        return tqdm(
            total=total,
            desc=self.desc,
            unit=self.unit,
            disable=self.disable,
            leave=self.leave,
            dynamic_ncols=True,
            file=self.file,
        )

    def __call__(self, done: int, total: int, scalars: Mapping[str, float] | None = None) -> None:
        with self._lock:
            done, total = int(done), int(total)
            if self._closed:
                return
            if self._bar is None:
                self.total = total
                self._bar = self._make(total)
            elif total != self._bar.total:
                self._bar.total = total
                self.total = total
            if scalars:
                if self.writer is not None:
                    for name, value in scalars.items():
                        self.writer.add_scalar(f"{self.tag_prefix}{name}", float(value), done)
                shown = {k: v for k, v in scalars.items() if self.postfix is None or k in self.postfix}
                if shown:
                    self._bar.set_postfix({k: _short(v) for k, v in shown.items()}, refresh=False)
            if done > self.done:
                self._bar.update(done - self.done)
                self.done = done
            if total and done >= total:
                self._close()

    def set_description(self, text: str) -> None:
        """A new label (e.g. the group being run)."""
        with self._lock:
            self.desc = text
            if self._bar is not None:
                self._bar.set_description_str(text)

    def reset(self, total: int | None = None) -> None:
        """Start over for a new loop (the bar is redrawn at 0)."""
        with self._lock:
            self._close()
            self._closed = False
            self._bar, self.done = None, 0
            self.total = total

    def _close(self) -> None:
        if self._bar is not None and not self._closed:
            self._bar.close()
        self._closed = True
        if self.writer is not None and hasattr(self.writer, "flush"):
            self.writer.flush()

    def close(self) -> None:
        with self._lock:
            self._close()

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def bar_shows(file=None) -> bool:
    """Whether a ``ProgressBar`` with ``disable=None`` would draw: ``file`` (default stderr) is a
    terminal (tqdm's rule) and the ``vger_jax`` logger was not set above INFO (the CLI's -q sets
    WARNING; a logger left at NOTSET, as in library use, does not hide bars)."""
    import logging
    import sys

    stream = sys.stderr if file is None else file
    try:
        tty = bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        tty = False
    return tty and logging.getLogger("vger_jax").level <= logging.INFO


def progress_bar(desc: str = "", *, enabled: bool = True, **kwargs) -> ProgressBar | None:
    """A ``ProgressBar(desc, **kwargs)`` where it would show something, else None.

    None when ``enabled`` is False, or when nothing would be drawn (``bar_shows``: stderr is not
    a terminal, or -q) and no ``writer`` takes the scalars: passed as ``progress_fn``, None keeps
    the callback out of the compiled loop, so the program is the one without progress (no cost
    at all), rather than a quiet bar called from inside it. ``disable=False`` forces a bar."""
    writer = kwargs.get("writer")
    if not enabled and writer is None:
        return None
    if kwargs.get("disable") is None and writer is None and not bar_shows(kwargs.get("file")):
        return None
    return ProgressBar(desc, **kwargs)


def _short(v: float) -> str:
    v = float(v)
    return f"{v:.3g}" if math.isfinite(v) and (v == 0 or 1e-3 <= abs(v) < 1e4) else f"{v:.2e}"
