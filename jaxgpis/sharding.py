"""Sweeps that outgrow one device: a ``vmap`` sharded over a named device mesh (``jax.sharding``).

Any batched function of the library -- ``vmap`` of :func:`jaxgpis.fit` over length scales, of the
idealised explorer's greedy segment, of the MJX rollout -- runs the same code on one CPU, on
several GPUs of one process, or on several hosts under ``jax.distributed``: the batch (leading)
axis is split over a one-axis mesh of all devices, everything else is replicated, and XLA runs
one slice of the batch per device. No communication is needed inside the sweep (the batch members
are independent), so it scales with the device count. See ``docs/sweeps.md``.

Example::

    import jaxgpis as gp
    from jaxgpis.sharding import sharded_vmap

    def score(l, X, y, Xq):                         # one batch member
        state = gp.fit(gp.GPISParams(length_scale=l), X, y, capacity=512)
        return gp.predict(state, Xq)

    sweep = sharded_vmap(score, in_axes=(0, None, None, None))   # mesh of jax.devices()
    mu, var = sweep(ls, X, y, Xq)                   # (B, q) each, sharded over the batch axis

Padding: a batch that is not a multiple of the device count is padded by repeating its last
member, and the padding is cut off the result (the cut result is then replicated over the mesh,
not sharded; pass ``unpad=False`` to keep the padded, sharded result).

Multi-host (``jax.distributed.initialize()``): ``jax.devices()`` are the global devices, so the
default mesh spans all hosts. Either every process passes the *whole* batch (identical on every
process; the default, checked by ``jax.device_put``) and gets the global result back (read it
with ``jax.experimental.multihost_utils.process_allgather``), or, with ``process_local=True``,
each process passes only its own slice (``jax.make_array_from_process_local_data``) and gets its
own slice of the result back.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import AxisType, Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

__all__ = [
    "batch_mesh",
    "batch_sharding",
    "pad_batch",
    "replicate",
    "shard_batch",
    "sharded_vmap",
    "unpad",
]

AXIS = "batch"


# ----------------------------------------------------------------------------------------------
# meshes and placement


def batch_mesh(devices: Sequence[jax.Device] | None = None, axis_name: str = AXIS) -> Mesh:
    """A one-axis mesh over ``devices`` (default: all devices, of every process).

    The axis type is ``Auto`` (sharding propagated by the compiler), so functions written for one
    device need no sharding annotations.

    Args:
        devices: the devices to split the batch over; default ``jax.devices()``.
        axis_name: name of the mesh axis.

    Returns:
        A :class:`jax.sharding.Mesh` of shape ``(len(devices),)``.
    """
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("batch_mesh: no devices")
    return jax.make_mesh(
        (len(devices),), (axis_name,), axis_types=(AxisType.Auto,), devices=devices
    )


def _axis(mesh: Mesh, axis_name: str | None) -> str:
    if axis_name is None:
        if len(mesh.axis_names) != 1:
            raise ValueError(
                f"mesh has axes {mesh.axis_names}: pass axis_name= to say which one is the batch"
            )
        return mesh.axis_names[0]
    if axis_name not in mesh.axis_names:
        raise ValueError(f"axis {axis_name!r} is not an axis of the mesh {mesh.axis_names}")
    return axis_name


def batch_sharding(mesh: Mesh | None = None, axis_name: str | None = None) -> NamedSharding:
    """``NamedSharding(mesh, P(axis_name))``: leading axis split over the mesh axis."""
    mesh = batch_mesh() if mesh is None else mesh
    return NamedSharding(mesh, P(_axis(mesh, axis_name)))


def _is_array(x: Any) -> bool:
    return isinstance(x, jax.Array | np.ndarray | np.generic)


def _global_value(x: Any) -> Any:
    """A value ``jax.device_put`` accepts for a multi-process sharding: committed arrays of this
    process's devices go through the host (no-op with one process, and for global arrays,
    which ``jax.device_put`` reshards itself)."""
    if (
        jax.process_count() == 1
        or not isinstance(x, jax.Array)
        or not x.committed
        or not x.is_fully_addressable
    ):
        return x
    if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        return jax.random.wrap_key_data(np.asarray(jax.random.key_data(x)), impl=x.dtype._impl)
    return np.asarray(x)


def _leaf_names(tree: Any) -> dict[str, Any]:
    return {
        (jax.tree_util.keystr(path) or "<root>"): leaf
        for path, leaf in jax.tree_util.tree_leaves_with_path(tree)
    }


def _batch_size(named: dict[str, Any], where: str) -> int:
    """The common leading size of the named leaves; ValueError naming the culprits otherwise."""
    sizes: dict[str, int] = {}
    for name, leaf in named.items():
        shape = np.shape(leaf)
        if len(shape) == 0:
            raise ValueError(f"{where}: {name} is a scalar: it has no batch axis to map over")
        sizes[name] = int(shape[0])
    if not sizes:
        raise ValueError(f"{where}: nothing to batch over (no array leaves with in_axes 0)")
    if len(set(sizes.values())) != 1:
        detail = ", ".join(f"{k}: {v}" for k, v in sizes.items())
        raise ValueError(f"{where}: batched leaves have different batch sizes ({detail})")
    (b,) = set(sizes.values())
    if b == 0:
        raise ValueError(f"{where}: empty batch")
    return b


def pad_batch(tree: Any, multiple: int, min_size: int = 0) -> tuple[Any, int]:
    """Pad the leading axis of every leaf to a multiple of ``multiple`` by repeating the last row.

    Args:
        tree: pytree of arrays of shape ``(B, ...)`` (the same ``B`` for all leaves; numpy,
            JAX or typed PRNG key arrays).
        multiple: the device count.
        min_size: pad to at least this many rows (then up to the multiple).

    Returns:
        ``(padded, B)``: leaves of shape ``(ceil(max(B, min_size) / multiple) * multiple,
        ...)`` and the original batch size.

    Raises:
        ValueError: scalar leaves, differing or zero batch sizes.
    """
    b = _batch_size(_leaf_names(tree), "pad_batch")
    bp = int(math.ceil(max(b, min_size) / multiple) * multiple)
    if bp == b:
        return tree, b
    idx = np.minimum(np.arange(bp), b - 1)

    def pad(x):
        return x[idx] if isinstance(x, jax.Array) else np.asarray(x)[idx]

    return jax.tree.map(pad, tree), b


def shard_batch(
    tree: Any,
    mesh: Mesh | None = None,
    *,
    axis_name: str | None = None,
    process_local: bool = False,
) -> tuple[Any, int]:
    """Place a batch on the mesh, split along its leading axis (padded to fit).

    Args:
        tree: pytree of arrays with a common leading batch size ``B``.
        mesh: default :func:`batch_mesh` over all devices.
        axis_name: the mesh axis to split over (default: the mesh's only axis).
        process_local: under ``jax.distributed``, ``tree`` is this process's slice of the
            batch; the global array is assembled with ``jax.make_array_from_process_local_data``
            (local batches of different sizes are padded to the largest). With one process this
            is the same as the default, where ``tree`` is the whole batch, identical on every
            process.

    Returns:
        ``(sharded, B)``: global arrays of shape ``(B_padded, ...)`` sharded as
        ``P(axis_name)`` over the mesh, and the batch size before padding (this process's ``B``
        with ``process_local``). Cut the padding with :func:`unpad`.
    """
    mesh = batch_mesh() if mesh is None else mesh
    sharding = batch_sharding(mesh, axis_name)
    if process_local:
        n_local = len(mesh.local_devices)
        b = _batch_size(_leaf_names(tree), "shard_batch")
        most = b
        if jax.process_count() > 1:  # every process must contribute the same number of rows
            from jax.experimental import multihost_utils

            most = int(np.max(multihost_utils.process_allgather(np.int64(b))))
        padded, b = pad_batch(tree, n_local, most)
        return jax.make_array_from_process_local_data(sharding, padded), b
    n_dev = mesh.shape[_axis(mesh, axis_name)]
    padded, b = pad_batch(tree, n_dev)
    padded = jax.tree.map(_global_value, padded)
    return jax.device_put(padded, sharding), b


def replicate(tree: Any, mesh: Mesh | None = None) -> Any:
    """Copy every array leaf of ``tree`` to all devices of the mesh (``P()``); other leaves
    (Python numbers, strings) pass through unchanged."""
    mesh = batch_mesh() if mesh is None else mesh
    rep = NamedSharding(mesh, P())
    return jax.tree.map(
        lambda x: jax.device_put(_global_value(x), rep) if _is_array(x) else x, tree
    )


def unpad(
    tree: Any,
    n: int,
    *,
    mesh: Mesh | None = None,
    process_local: bool = False,
    axis_name: str | None = None,
) -> Any:
    """Cut a padded batch back to its first ``n`` members.

    Args:
        tree: output of a sharded computation, leaves ``(B_padded, ...)``.
        n: batch size before padding (from :func:`shard_batch`).
        mesh: the mesh (needed with ``process_local`` only).
        process_local: return this process's slice (``n`` is then the local batch size), as
            host-local arrays (``multihost_utils.global_array_to_host_local_array``).
        axis_name: the batch axis of the mesh (with ``process_local``).

    Returns:
        Leaves ``(n, ...)``. Without padding (``B_padded == n``) the global arrays are returned
        as they are, still sharded; a cut array is replicated over the mesh.
    """
    if process_local and jax.process_count() > 1:
        from jax.experimental import multihost_utils

        if mesh is None:
            raise ValueError("unpad(process_local=True) needs the mesh")
        spec = P(_axis(mesh, axis_name))
        tree = multihost_utils.global_array_to_host_local_array(tree, mesh, spec)

    def cut(x):
        return x if x.shape[0] == n else x[:n]

    return jax.tree.map(cut, tree)


# ----------------------------------------------------------------------------------------------
# sharded vmap


def _normalise_axes(in_axes: Any, n_args: int, static: frozenset[int]) -> tuple[Any, ...]:
    if isinstance(in_axes, list):
        in_axes = tuple(in_axes)
    if isinstance(in_axes, tuple):
        if len(in_axes) != n_args:
            raise ValueError(
                f"sharded_vmap: in_axes has {len(in_axes)} entries but the function was called "
                f"with {n_args} positional arguments"
            )
        axes = in_axes
    else:
        axes = tuple(None if i in static else in_axes for i in range(n_args))
    for i, ax in enumerate(axes):
        leaves = jax.tree.leaves(ax, is_leaf=lambda x: x is None)
        if any(a is not None and a != 0 for a in leaves):
            raise ValueError(
                f"sharded_vmap: in_axes for argument {i} is {ax!r}; only 0 (batched along the "
                "leading axis) or None (replicated) are supported -- move the batch axis first"
            )
        if i in static and any(a is not None for a in leaves):
            raise ValueError(f"sharded_vmap: static argument {i} cannot be batched (in_axes 0)")
    return axes


def _batched_flags(ax: Any, arg: Any) -> list[bool]:
    """For each leaf of ``arg`` (in ``jax.tree.leaves`` order): is it batched under the
    in_axes prefix ``ax``? Raises ValueError when ``ax`` is not a prefix of ``arg``. (The
    user's pytree is never rebuilt, so dataclasses that validate their fields are safe.)"""
    axes, treedef = jax.tree.flatten(ax, is_leaf=lambda x: x is None)
    subtrees = treedef.flatten_up_to(arg)
    return [a == 0 for a, sub in zip(axes, subtrees, strict=True) for _ in jax.tree.leaves(sub)]


def _cpu_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _cpu_deadlock_hazard(mesh: Mesh) -> bool:
    """XLA:CPU runs device programs on its intra-op pool (one thread per core); jaxlib's batched
    LAPACK kernels (Cholesky, triangular solve) block a pool thread while waiting for sub-tasks
    queued on the same pool, so with as many CPU devices as cores every thread can end up
    waiting (seen with jaxlib 0.10.2, 2 forced host devices on 2 cores)."""
    local = mesh.local_devices
    return len(local) > 1 and local[0].platform == "cpu" and len(local) >= _cpu_cores()


def _warn_cpu_deadlock(mesh: Mesh) -> None:
    """Warn when an explicit ``chunk=None`` takes the deadlock-prone path."""
    local = mesh.local_devices
    if _cpu_deadlock_hazard(mesh):
        warnings.warn(
            f"sharded_vmap over {len(local)} CPU devices on {_cpu_cores()} cores: batched "
            "LAPACK calls (e.g. GPIS fits of a few hundred points) can deadlock XLA:CPU's "
            "thread pool; the default chunk='auto' avoids it (chunk=1 here)",
            RuntimeWarning,
            stacklevel=4,
        )


_PROGRAMS: dict[Any, Callable[..., Any]] = {}
_MAX_PROGRAMS = 128


def _program(
    fn: Callable[..., Any],
    axes: tuple[Any, ...],
    n_args: int,
    static_argnums: frozenset[int],
    mesh: Mesh,
    axis_name: str | None,
    chunk: int | None,
) -> Callable[..., Any]:
    """The jitted program; shared by every :class:`ShardedVmap` of the same ``fn``, axes, mesh
    and chunk (so ``unpad=False`` / ``process_local`` variants reuse the compilation).

    ``chunk=None``: ``jit(vmap(fn))`` with batch-sharded inputs and outputs; XLA's SPMD
    partitioner splits the batch. ``chunk=k``: ``shard_map`` over the batch axis, each device
    running ``lax.map(fn, local_batch, batch_size=k)`` (``k`` members at a time, vmapped).
    """
    key = (fn, repr(axes), n_args, static_argnums, mesh, axis_name, chunk)
    if key in _PROGRAMS:
        return _PROGRAMS[key]
    static = sorted(static_argnums)
    dyn_index = [i for i in range(n_args) if i not in static_argnums]
    dyn_axes = tuple(axes[i] for i in dyn_index)
    batch = P(_axis(mesh, axis_name))

    def program(kw_items, static_vals, *dyn):
        kwargs = dict(kw_items)

        def one(*dyn_one):
            args: list[Any] = [None] * n_args
            for i, v in zip(dyn_index, dyn_one, strict=True):
                args[i] = v
            for i, v in zip(static, static_vals, strict=True):
                args[i] = v
            return fn(*args, **kwargs)

        if chunk is None:
            return jax.vmap(one, in_axes=dyn_axes)(*dyn)
        flags = [f for ax, a in zip(dyn_axes, dyn, strict=True) for f in _batched_flags(ax, a)]
        leaves, treedef = jax.tree.flatten(dyn)

        def local(*lv):  # this device's shard of the batched leaves, all of the others
            def member(bx):
                it = iter(bx)
                full = [next(it) if f else x for x, f in zip(lv, flags, strict=True)]
                return one(*jax.tree.unflatten(treedef, full))

            bx = [x for x, f in zip(lv, flags, strict=True) if f]
            return jax.lax.map(member, bx, batch_size=chunk)

        specs = tuple(batch if f else P() for f in flags)
        # check_vma=False: the members never communicate, and library code such as
        # ``lax.cond(moved, add, identity)`` mixes per-member and replicated branch values
        return jax.shard_map(local, mesh=mesh, in_specs=specs, out_specs=batch, check_vma=False)(
            *leaves
        )

    jitted = jax.jit(program, static_argnums=(0, 1), out_shardings=NamedSharding(mesh, batch))
    if len(_PROGRAMS) >= _MAX_PROGRAMS:
        _PROGRAMS.pop(next(iter(_PROGRAMS)))
    _PROGRAMS[key] = jitted
    return jitted


class ShardedVmap:
    """``vmap(fn)``, jit-compiled with the batch axis sharded over a device mesh.

    Made by :func:`sharded_vmap`; call it like the vmapped function. ``place`` and ``lower``
    expose the two halves (placing the inputs, compiling) for timing and inspection.
    """

    def __init__(
        self,
        fn: Callable[..., Any],
        in_axes: Any,
        mesh: Mesh | None,
        axis_name: str | None,
        static_argnums: Sequence[int],
        unpad: bool,
        process_local: bool,
        chunk: int | None | str = "auto",
    ):
        if chunk != "auto" and chunk is not None and (isinstance(chunk, str) or int(chunk) < 1):
            raise ValueError(
                f"sharded_vmap: chunk must be 'auto', a positive integer or None, got {chunk!r}"
            )
        self._chunk = chunk if chunk in ("auto", None) else int(chunk)
        self.fn = fn
        self.in_axes = in_axes
        self._mesh = mesh
        self.axis_name = axis_name
        self.static_argnums = frozenset(int(i) for i in static_argnums)
        self.unpad = unpad
        self.process_local = process_local

    @property
    def chunk(self) -> int | None:
        """The members per device step: ``"auto"`` resolves to 1 where batched LAPACK calls
        can deadlock XLA:CPU (as many CPU devices as cores), else ``None`` (one ``vmap``)."""
        if self._chunk == "auto":
            return 1 if _cpu_deadlock_hazard(self.mesh) else None
        return self._chunk

    @property
    def mesh(self) -> Mesh:
        """The mesh (default: :func:`batch_mesh` of all devices, made at the first call)."""
        if self._mesh is None:
            self._mesh = batch_mesh()
        return self._mesh

    def _program(self, axes: tuple[Any, ...], n_args: int) -> Callable[..., Any]:
        return _program(
            self.fn, axes, n_args, self.static_argnums, self.mesh, self.axis_name, self.chunk
        )

    _warned = False

    def place(self, *args: Any) -> tuple[tuple[Any, ...], int]:
        """Validate, pad and place the positional arguments on the mesh.

        Returns:
            ``(placed, B)``: the arguments (batched leaves padded and sharded over the mesh,
            replicated array leaves on every device, everything else as given) and the batch
            size before padding.

        Raises:
            ValueError: bad ``in_axes``, scalar batched leaves, differing batch sizes.
        """
        axes = _normalise_axes(self.in_axes, len(args), self.static_argnums)
        mesh = self.mesh
        if self._chunk is None and not self._warned:
            self._warned = True
            _warn_cpu_deadlock(mesh)
        flat: list[tuple[list[Any], Any, list[bool]] | None] = []
        named: dict[str, Any] = {}  # batched leaves, by a readable name
        for i, (ax, arg) in enumerate(zip(axes, args, strict=True)):
            if i in self.static_argnums:
                flat.append(None)
                continue
            try:
                flags = _batched_flags(ax, arg)
            except ValueError as e:
                raise ValueError(
                    f"sharded_vmap: in_axes for argument {i} ({ax!r}) is not a prefix of its "
                    f"structure: {e}"
                ) from None
            paths, treedef = jax.tree_util.tree_flatten_with_path(arg)
            for (path, leaf), f in zip(paths, flags, strict=True):
                if f:
                    named[f"argument {i}{jax.tree_util.keystr(path)}"] = leaf
            flat.append(([leaf for _, leaf in paths], treedef, flags))
        _batch_size(named, "sharded_vmap")  # clear errors before padding
        sharded, b = shard_batch(
            list(named.values()), mesh, axis_name=self.axis_name, process_local=self.process_local
        )
        rep = NamedSharding(mesh, P())
        it = iter(sharded)
        placed = []
        for arg, entry in zip(args, flat, strict=True):
            if entry is None:
                placed.append(arg)
                continue
            leaves, treedef, flags = entry
            new = [
                next(it) if f else (jax.device_put(_global_value(x), rep) if _is_array(x) else x)
                for x, f in zip(leaves, flags, strict=True)
            ]
            placed.append(jax.tree.unflatten(treedef, new))
        return tuple(placed), b

    def _call_args(self, placed: tuple[Any, ...], kwargs: dict[str, Any]):
        static = tuple(placed[i] for i in sorted(self.static_argnums))
        dyn = tuple(a for i, a in enumerate(placed) if i not in self.static_argnums)
        kw = tuple(sorted(kwargs.items()))
        axes = _normalise_axes(self.in_axes, len(placed), self.static_argnums)
        return self._program(axes, len(placed)), (kw, static, *dyn)

    def lower(self, *args: Any, **kwargs: Any):
        """``jax.jit(...).lower`` of the sharded program for these arguments (for compile
        timing / HLO inspection); returns ``(lowered, placed_call_args, B)`` where
        ``lowered.compile()(*placed_call_args[2:])`` runs it."""
        placed, b = self.place(*args)
        prog, call = self._call_args(placed, kwargs)
        return prog.lower(*call), call, b

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        placed, b = self.place(*args)
        prog, call = self._call_args(placed, kwargs)
        out = prog(*call)
        if not self.unpad:
            return out
        return unpad(
            out, b, mesh=self.mesh, process_local=self.process_local, axis_name=self.axis_name
        )


def sharded_vmap(
    fn: Callable[..., Any],
    in_axes: Any = 0,
    *,
    mesh: Mesh | None = None,
    axis_name: str | None = None,
    static_argnums: int | Sequence[int] = (),
    unpad: bool = True,
    process_local: bool = False,
    chunk: int | None | str = "auto",
) -> ShardedVmap:
    """``jax.jit(jax.vmap(fn, in_axes))`` with the batch split over the devices of ``mesh``.

    Works unchanged on one device (no padding, nothing to split), several devices of one
    process, and several processes under ``jax.distributed``.

    Args:
        fn: the function of one batch member; may itself be jitted. Its outputs get a leading
            batch axis (``out_axes=0``), sharded over the mesh.
        in_axes: per positional argument (a tuple, or one value for all), ``0`` (batched along
            the leading axis) or ``None`` (replicated on every device), or a pytree prefix of
            those for an argument, as for ``jax.vmap``. Other axes are not supported: move the
            batch axis first.
        mesh: default :func:`batch_mesh` of ``jax.devices()``, made at the first call.
        axis_name: the mesh axis to shard over (default: the mesh's only axis).
        static_argnums: positional arguments passed to ``fn`` as compile-time constants
            (hashable: shapes, strings, a :class:`~jaxgpis.shapes.Shape`); their in_axes entry
            must be ``None``. Keyword arguments of the call are static too (hashable); pass
            array constants positionally with in_axes ``None``.
        unpad: cut the padding off the result (default). With ``False`` the result keeps the
            padded batch ``ceil(B / devices) * devices`` and stays sharded.
        process_local: under ``jax.distributed``, each process passes its own slice of the
            batch (sizes may differ; all are padded to the largest) and gets its own slice of
            the result back. By default every process passes the whole batch and gets the
            global result.
        chunk: ``"auto"`` (default): ``1`` where batched LAPACK calls can deadlock XLA:CPU's
            thread pool (as many CPU devices as cores, jaxlib 0.10.2; see ``docs/sweeps.md``),
            else ``None``. ``None``: each device evaluates its share of the batch as one
            ``vmap`` (warns where the hazard exists). An integer ``k``: each device loops over
            its share ``k`` members at a time (``shard_map`` + ``lax.map(..., batch_size=k)``):
            memory for ``k`` members instead of ``B / devices`` (e.g. GPIS factors of
            capacity² each).

    Returns:
        A :class:`ShardedVmap`: ``f(*args, **static_kwargs) -> outputs`` with leaves
        ``(B, ...)``.

    Raises:
        ValueError: (at call) bad ``in_axes``, a scalar batched leaf, batched leaves with
            different leading sizes, an empty batch.
    """
    if isinstance(static_argnums, int):
        static_argnums = (static_argnums,)
    return ShardedVmap(
        fn, in_axes, mesh, axis_name, tuple(static_argnums), unpad, process_local, chunk
    )
