"""A trained policy as a product: load it, steer it by naming a reward, act in the env's own space.

`load_policy(PATH)` takes a run directory (its newest intact checkpoint) or a file `Policy.export`
wrote; `Run.policy()` is the same for a run. A `Policy` holds only what acting reads: the
backbone's `acting` part of the agent state (the actor, a finite family's embedding table, DrQ-v2's
encoder), the observation normalizer, what names the rewards it was trained on, and the env's
action bounds. It builds no critic, optimizer or replay: its template is a `jax.eval_shape`.

`predict(obs, reward=None)` normalizes observations as training did, conditions on `reward` and
returns actions scaled into the env's bounds. `reward` is None (the nominal), a label of the
family's rows (`rewards()` lists them; a `--tasks` run's tasks are its rows), an instance such as
'run_at(v=3)' parsed by the language, or a psi vector. A reward the policy was not trained for is
a UsageError that says what it can be steered to. Instances and psi vectors of a continuous family
need the compiled spec, which is compiled on first use (labels and the nominal do not).

An exported policy is one `.npz`, our own format like the checkpoints (arrays by name that NumPy
alone reads, nothing executed on load, unlike a pickle): the acting leaves under their checkpoint
names, `obs_norm/...`, `member_rep` where rows with identical rewards were merged, the finite
family's `members`, and `meta`, a JSON document as uint8 bytes (the spec's text, path, compile seed
and hash, the training config, the conditioning, the nominal row or vector, the row labels, the
spaces and action bounds, the run id, checkpoint and env step).
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import jax
import numpy as np

from rcrl_backend import checkpoint, rcrl
from rcrl_backend.agents import Spaces
from rcrl_backend.config import TrainConfig
from rcrl_backend.errors import UsageError
from rcrl_backend.normalize import ObsNormalizer

FORMAT = 1  # of exported files


@dataclass
class Policy:
    """A policy that acts in its env's own observation and action spaces (see the module docstring)."""

    cfg: TrainConfig
    state: object  # the backbone's `acting` part of the agent state
    obs_norm: ObsNormalizer
    cond: rcrl.Conditioning
    nominal_cond: object  # row (int) or vector (list) the nominal acts under
    labels: list[str] | None  # a finite family's rows (row 0 the nominal); a `--tasks` run's tasks
    members: np.ndarray | None  # (M, p) psi of those rows
    member_rep: np.ndarray | None  # rows merged for identical rewards: each row's representative
    obs_shape: tuple[int, ...]  # what the agent reads: a state vector, or (H, W, 3 S) frame stacks
    action_low: np.ndarray
    action_high: np.ndarray
    source: dict  # the spec's text and what recompiles it (`run.recompile`)
    meta: dict  # run id, checkpoint, env step
    _compiled: object = field(default=None, repr=False)
    _frames: np.ndarray | None = field(default=None, repr=False)
    _key: jax.Array | None = field(default=None, repr=False)  # sampling's, made on first use

    # -- acting ----------------------------------------------------------------------------------

    def predict(self, obs, reward=None, deterministic: bool = True, key: jax.Array | None = None) -> np.ndarray:
        """Actions in the env's action space for one observation or a batch (leading axes), in the
        env's own observation space; `reward` picks the conditioning (module docstring), or a list
        of one reward per row of a batch conditions each row on its own. A pixel
        policy takes (H, W, 3) frames, stacked here since the last `reset`, or whole (H, W, 3 S)
        stacks. Sampled actions (`deterministic=False`) draw from `key`, else from the policy's own."""
        obs = self._observed(np.asarray(obs))
        if isinstance(reward, (list, tuple)) and reward and not isinstance(reward[0], (int, float, np.number)):
            if len(reward) != obs.shape[0] or obs.ndim != len(self.obs_shape) + 1:
                raise UsageError(f"one reward per observation: got {len(reward)} rewards for observations of "
                                 f"shape {obs.shape}")
            cond = np.stack([self.condition(r) for r in reward])  # one reward per row of the batch
        else:
            cond = self.condition(reward)
        if key is None and deterministic:
            key = _unused_key()  # what the actor's signature takes; no PRNG program compiled
        elif key is None:
            self._key, key = jax.random.split(jax.random.key(0) if self._key is None else self._key)
        action = np.asarray(self.cfg.backbone.act(self.state, self.obs_norm(obs), cond, key, deterministic),
                            np.float64)
        scaled = self.action_low + (np.clip(action, -1.0, 1.0) + 1.0) * 0.5 * (self.action_high - self.action_low)
        return scaled.astype(self.action_low.dtype)

    def reset(self) -> None:
        """Forget a pixel policy's frame stack (a new episode starts with its first frame)."""
        self._frames = None

    def _observed(self, obs: np.ndarray) -> np.ndarray:
        shape = self.obs_shape
        if self.cfg.obs == "pixels" and obs.shape[-3:] == shape[:2] + (3,) and shape[2] != 3:
            frames = np.asarray(obs, np.uint8)  # one frame per env: push it onto the stacks
            if self._frames is None or self._frames.shape[:-1] != frames.shape[:-1]:
                self._frames = np.concatenate([frames] * (shape[2] // 3), axis=-1)
            self._frames = np.concatenate([self._frames[..., 3:], frames], axis=-1)
            return self._frames
        if obs.shape[obs.ndim - len(shape):] != shape:
            frame = f" or (H, W, 3) frames {shape[:2] + (3,)}" if self.cfg.obs == "pixels" else ""
            raise UsageError(f"the policy reads observations of shape {shape}{frame} (with any leading batch "
                             f"axes); got {obs.shape}")
        return obs if self.cfg.obs == "pixels" else obs.astype(np.float32)

    # -- what it is steered by --------------------------------------------------------------------

    def rewards(self) -> list[str]:
        """What `predict(..., reward=R)` takes: the family's row labels (a finite family or the
        tasks), a continuous family's parameterised rewards with their ranges, or only the nominal."""
        if self.cond.kind == "none":
            return ["nominal"]
        if self.labels is not None:
            return list(self.labels)
        family = self._family()
        spec = self.compiled.spec
        out = [f"{family.name}: psi vectors"]
        for name in family.rewards:
            params = spec.rewards[name].params
            if params:
                out.append(f"{name}(" + ", ".join(f"{p.name} in [{p.low:g}, {p.high:g}]" for p in params) + ")")
        return out

    def condition(self, reward=None):
        """The conditioning input `reward` (see `predict`) gives: a row, or a standardized vector."""
        if reward is None:
            return self._cond_value(self.nominal_cond)
        if self.cond.kind == "none":
            raise UsageError("the policy was trained without reward conditioning: it acts under its nominal "
                             "reward only (reward=None)")
        if isinstance(reward, str) and self.labels is not None and reward in self.labels:
            return self._cond_value(self.labels.index(reward))
        psi = np.asarray(self.compiled.with_nominal(reward, "reward").nominal_psi, np.float64) \
            if isinstance(reward, str) else np.asarray(reward, np.float64)
        if psi.shape != (len(self.compiled.nominal_psi),):
            raise UsageError(f"a psi vector of this spec has {len(self.compiled.nominal_psi)} values; got shape "
                             f"{psi.shape}")
        if self.members is not None:
            rows = np.flatnonzero(np.all(np.isclose(self.members, psi, atol=1e-6), axis=1))
            if not len(rows):
                shown = ", ".join(self.labels[:8]) + (" ..." if len(self.labels) > 8 else "")
                raise UsageError(f"{reward if isinstance(reward, str) else 'that psi'} is not a reward the policy "
                                 f"was trained on; it is steered to the family's rows ({shown}): see rewards()")
            return self._cond_value(int(rows[0]))
        try:
            vector = self._family().condition(psi)
        except ValueError as err:
            raise UsageError(f"{reward if isinstance(reward, str) else 'that psi'}: {err}; the policy was "
                             f"trained on the family's support only") from None
        return self._cond_value(self.nominal_cond if vector is None else vector)

    def _cond_value(self, cond):
        if self.cond.kind == "embedding":
            row = int(cond)
            return np.int32(row if self.member_rep is None else self.member_rep[row])
        if self.cond.kind == "vector":
            return np.asarray(cond, np.float32)
        return np.int32(0)

    @property
    def compiled(self):
        """The run's spec, compiled on first use (parsing an instance needs it)."""
        if self._compiled is None:
            from rcrl_backend.run import recompile

            self._compiled = recompile(self.source["text"], self.source)
        return self._compiled

    def _family(self):
        return self.compiled.family(self.cfg.tasks or self.cfg.family)

    # -- export ----------------------------------------------------------------------------------

    def export(self, path: Path | str) -> Path:
        """Write the policy as one `.npz` (the module docstring says what it holds); -> its path."""
        from rcrl_backend.run import write_atomic

        path = Path(path)
        names, leaves, _ = checkpoint.named_leaves(self.state)
        arrays = {f"agent/{n}": np.asarray(v) for n, v in zip(names, leaves)}
        arrays |= {f"obs_norm/{k}": v for k, v in self.obs_norm.state_dict().items()}
        if self.member_rep is not None:
            arrays["member_rep"] = np.asarray(self.member_rep)
        if self.members is not None:
            arrays["members"] = np.asarray(self.members)
        meta = {"format": FORMAT, "config": json.loads(self.cfg.model_dump_json()), "source": self.source,
                "cond": {"kind": self.cond.kind, "num": self.cond.num, "dim": self.cond.dim},
                "nominal_cond": self.nominal_cond, "labels": self.labels, "obs_shape": list(self.obs_shape),
                "action_low": self.action_low.tolist(), "action_high": self.action_high.tolist(),
                "action_dtype": str(self.action_low.dtype), **self.meta}
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        write_atomic(path, buffer.getvalue())
        return path


def load_policy(path: Path | str) -> Policy:
    """The policy of a run directory (its newest intact checkpoint) or of an exported `.npz`."""
    path = Path(path)
    if path.is_dir():
        return _from_run(path)
    if not path.is_file():
        raise UsageError(f"{path}: no such run directory or exported policy")
    return _from_file(path)


def _unused_key() -> jax.Array:
    """A PRNG key without running a PRNG program (key(0)'s data): for calls that draw nothing."""
    return jax.random.wrap_key_data(np.zeros(2, np.uint32), impl="threefry2x32")


def _template(cfg: TrainConfig, spaces: Spaces, cond: rcrl.Conditioning):
    backbone = cfg.backbone
    return backbone.acting(jax.eval_shape(lambda k: backbone.init(k, spaces, cond, cfg.agent), _unused_key()))


def _from_run(path: Path) -> Policy:
    from rcrl_backend.run import RunDir

    run = RunDir(path)
    setup = run.setup(run.config)
    template = _template(setup.cfg, setup.spaces, setup.cond)
    wanted = lambda name: name.startswith("obs_norm/") or name == "member_rep"  # noqa: E731
    ckpt, ((state, meta), arrays) = run.open_checkpoint(
        lambda p: (checkpoint.load_agent(p, template), checkpoint.read_state(p, wanted)))
    obs_norm = ObsNormalizer(setup.spaces.obs_dim, setup.cfg.normalize_obs)
    obs_norm.load_state_dict({k.removeprefix("obs_norm/"): v for k, v in arrays.items() if k != "member_rep"})
    finite = setup.cond.kind == "embedding"
    nominal = setup.nominal_cond
    info = run.info
    return Policy(
        cfg=setup.cfg, state=state, obs_norm=obs_norm, cond=setup.cond,
        nominal_cond=int(nominal) if finite or setup.cond.kind == "none" else [float(x) for x in np.ravel(nominal)],
        labels=list(setup.family.labels) if finite else None,
        members=np.asarray(setup.family.members, np.float64) if finite else None,
        member_rep=arrays.get("member_rep"), obs_shape=tuple(setup.spaces.obs_shape),
        action_low=np.asarray(setup.binding.action_low), action_high=np.asarray(setup.binding.action_high),
        source={"text": run.spec_source(), **{k: info[k] for k in ("spec", "compile_seed", "spec_hash", "reward")
                                              if k in info}},
        meta={"run_id": run.run_id, "run": str(run.path), "checkpoint": ckpt.name, "env_steps": meta.get("env_steps")},
        _compiled=setup.compiled)


def _from_file(path: Path) -> Policy:
    try:
        with np.load(path) as saved:
            arrays = {name: saved[name] for name in saved.files}
        meta = json.loads(arrays.pop("meta").tobytes())
        if meta.get("format") != FORMAT:
            raise ValueError(f"format {meta.get('format')!r}, this version reads {FORMAT}")
        cfg = TrainConfig.model_validate(meta["config"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise UsageError(f"{path} is not an exported policy ({type(err).__name__}: {err})") from None
    cond = rcrl.Conditioning(**meta["cond"])
    obs_shape = tuple(meta["obs_shape"])
    spaces = Spaces(obs_shape, len(meta["action_low"]))
    template = _template(cfg, spaces, cond)
    names, leaves, treedef = checkpoint.named_leaves(template)
    try:
        restored = [checkpoint.restore_leaf(path, n, arrays[f"agent/{n}"], like) for n, like in zip(names, leaves)]
    except KeyError as err:
        raise UsageError(f"{path} lacks the actor array {err}") from None
    except checkpoint.Damaged as err:
        raise UsageError(str(err)) from None
    obs_norm = ObsNormalizer(int(np.prod(obs_shape)), cfg.normalize_obs)
    obs_norm.load_state_dict({k.removeprefix("obs_norm/"): v for k, v in arrays.items() if k.startswith("obs_norm/")})
    dtype = np.dtype(meta["action_dtype"])
    return Policy(cfg=cfg, state=jax.tree.unflatten(treedef, restored), obs_norm=obs_norm, cond=cond,
                  nominal_cond=meta["nominal_cond"], labels=meta["labels"], members=arrays.get("members"),
                  member_rep=arrays.get("member_rep"), obs_shape=obs_shape,
                  action_low=np.asarray(meta["action_low"], dtype), action_high=np.asarray(meta["action_high"], dtype),
                  source=meta["source"],
                  meta={k: meta.get(k) for k in ("run_id", "run", "checkpoint", "env_steps")})


def export_onnx(policy: Policy, path: Path | str) -> Path:
    """Write the policy's deterministic actor as an ONNX graph (jax2onnx, the `onnx` extra): inputs
    `obs` (B, *obs_shape) in the env's own space (uint8 frame stacks for pixels) and, for a
    conditioned policy, `cond` (B,) int32 rows or (B, d) float32 vectors (`Policy.condition` gives
    them); output `action` (B, A) in the env's bounds. Observation normalization and action scaling
    are part of the graph; the labels, the nominal row or vector and the spec hash go into its
    metadata. An operation jax2onnx cannot convert is a UsageError that names it."""
    try:
        import onnx
        from jax2onnx import to_onnx
    except ImportError:
        raise UsageError("ONNX export needs jax2onnx and onnx: pip install 'rewardlang[onnx]'") from None
    import jax.numpy as jnp

    from rcrl_backend.normalize import EPS

    path = Path(path)
    backbone, normalize = policy.cfg.backbone, policy.obs_norm.enabled
    state = backbone.exported(policy.state)
    mean, std = (jnp.asarray(policy.obs_norm.rms.mean, jnp.float32),
                 jnp.asarray(np.sqrt(policy.obs_norm.rms.var + EPS), jnp.float32))
    low, high = jnp.asarray(policy.action_low, jnp.float32), jnp.asarray(policy.action_high, jnp.float32)

    def actor(obs, cond):
        obs = (obs - mean) / std if normalize else obs
        action = backbone.act(state, obs, cond, jax.random.key(0), True)
        return low + (action + 1.0) * 0.5 * (high - low)

    obs_dtype = jnp.uint8 if policy.cfg.obs == "pixels" else jnp.float32
    inputs = [jax.ShapeDtypeStruct(("B", *policy.obs_shape), obs_dtype)]
    names = ["obs"]
    if policy.cond.kind == "none":
        fn = lambda obs: actor(obs, np.int32(0))  # noqa: E731
    else:
        fn = actor
        inputs.append(jax.ShapeDtypeStruct(("B",) if policy.cond.kind == "embedding" else ("B", policy.cond.dim),
                                           jnp.int32 if policy.cond.kind == "embedding" else jnp.float32))
        names.append("cond")
    try:
        model = to_onnx(fn, inputs, input_names=names, output_names=["action"], model_name="rewardlang_policy")
    except (NotImplementedError, ValueError, TypeError, KeyError) as err:
        raise UsageError(f"the {policy.cfg.agent.name} actor does not convert to ONNX: {type(err).__name__}: "
                         f"{err}") from None
    info = {"labels": policy.labels, "nominal_cond": policy.nominal_cond, "cond": policy.cond.kind,
            "spec_hash": policy.source.get("spec_hash"), "run_id": policy.meta.get("run_id"),
            "env_steps": policy.meta.get("env_steps")}
    for key, value in info.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, json.dumps(value)
    from rcrl_backend.run import write_atomic

    write_atomic(path, model.SerializeToString())
    onnx.checker.check_model(str(path))
    return path
