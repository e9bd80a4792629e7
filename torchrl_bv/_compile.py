"""A function compiled by :func:`torch.compile` at its first call, or run eagerly if that fails.

The one mechanism behind every ``compile=`` option of the package (the training steps of
:mod:`torchrl_bv.trainers.compiled`, the imagined step of
:class:`~torchrl_bv.envs.ModelEnv`):

- the function is compiled once, at its first call (with ``dynamic=False``: the shapes of
  the first call; another shape compiles another graph, which :attr:`LazyCompiled.graphs`
  counts);
- every instance compiles its own copy of the function's code, so that Dynamo's cache
  (kept per code object, at most ``torch._dynamo.config.cache_size_limit`` entries) is
  never shared between, say, two trainers of one process, and dies with its owner;
- if :func:`torch.compile` is missing or fails (no C++ compiler for inductor, an operation
  Dynamo cannot trace, ...), one warning line is logged (logger ``torchrl_bv.compile``)
  and the eager function runs from then on.
"""

from __future__ import annotations

import logging
import time
import types
from collections.abc import Callable
from typing import Any

import torch

__all__ = ["NOT_COMPILED", "LazyCompiled", "check_compile_flag", "log"]

log = logging.getLogger("torchrl_bv.compile")

#: What :meth:`LazyCompiled.compiled_call` returns when the function is not compiled.
NOT_COMPILED = object()


def check_compile_flag(value: Any, name: str = "compile") -> bool:
    """``value`` if it is a bool; else one-line :class:`ValueError` naming ``name``.

    Examples:
        >>> check_compile_flag(True)
        True
        >>> check_compile_flag("yes")
        Traceback (most recent call last):
        ...
        ValueError: compile must be a bool, got 'yes'
    """
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be a bool, got {value!r}")
    return value


def _own_code(fn: Callable) -> Callable:
    """A copy of the function (or bound method) ``fn`` with its own code object.

    Dynamo keeps its cache per code object: a copy gives this instance a cache of its own.
    """
    if isinstance(fn, types.MethodType):
        return types.MethodType(_own_code(fn.__func__), fn.__self__)
    return types.FunctionType(
        fn.__code__.replace(), fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__
    )


class LazyCompiled:
    """``fn`` compiled at its first call; ``fn`` itself after a failure (one log line).

    Args:
        fn: a Python function, closure or bound method.
        what: what is compiled, for the log lines (e.g. ``"the training step"``).

    Keyword Args:
        fullgraph: refuse graph breaks (a break is then a failure, and ``fn`` runs
            eagerly). Defaults to ``True``.

    Attributes:
        compile_seconds: wall time of the first call (compilation included); ``None``
            before it.
        graphs: graphs compiled so far (1 after the first call; more means recompilation).
        failed: the one-line reason compilation failed, or ``None``.

    Examples:
        >>> import torch
        >>> double = LazyCompiled(lambda x: 2 * x, "a doubling")
        >>> double(torch.ones(2))  # compiled here (eager if torch.compile fails)
        tensor([2., 2.])
        >>> double.failed is None or isinstance(double.failed, str)
        True
    """

    def __init__(self, fn: Callable, what: str, *, fullgraph: bool = True) -> None:
        self.fn = fn
        self.what = what
        self.fullgraph = fullgraph
        self.compile_seconds: float | None = None
        self.graphs = 0
        self.failed: str | None = None
        self._compiled: Callable | None = None

    def _backend(self, graph: torch.fx.GraphModule, example_inputs: list) -> Callable:
        self.graphs += 1
        return self._inductor(graph, example_inputs)

    def _build(self) -> Callable:
        compile_fn = getattr(torch, "compile", None)
        if compile_fn is None:
            raise RuntimeError(f"torch {torch.__version__} has no torch.compile")
        from torch._dynamo import lookup_backend

        self._inductor = lookup_backend("inductor")
        return compile_fn(
            _own_code(self.fn), backend=self._backend, fullgraph=self.fullgraph, dynamic=False
        )

    def fail(self, err: BaseException) -> None:
        """Records the failure ``err`` and logs it (one line); ``fn`` runs from now on."""
        first = (str(err).strip().splitlines() or [""])[0][:200]
        self.failed = f"{type(err).__name__}: {first}" if first else type(err).__name__
        self._compiled = None
        log.warning("torch.compile of %s failed (%s); running it eagerly", self.what, self.failed)

    def compiled_call(self, *args: Any) -> Any:
        """The compiled function's result, or :data:`NOT_COMPILED` (``fn`` was not run)."""
        if self.failed is not None:
            return NOT_COMPILED
        first = self._compiled is None
        begin = time.perf_counter()
        try:
            if first:
                self._compiled = self._build()
            out = self._compiled(*args)
        except Exception as err:  # noqa: BLE001 (any failure of the compiler: run eagerly)
            self.fail(err)
            return NOT_COMPILED
        if first:
            self.compile_seconds = time.perf_counter() - begin
            log.info("compiled %s in %.1f s", self.what, self.compile_seconds)
        return out

    def __call__(self, *args: Any) -> Any:
        """The compiled function's result, or ``fn(*args)`` if compiling failed."""
        out = self.compiled_call(*args)
        return self.fn(*args) if out is NOT_COMPILED else out
