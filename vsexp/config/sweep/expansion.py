"""The sweep expanded: the product of its blocks (`Expansion`), episode ids, seeds and groups,
and the chunks sent to workers (`EpisodeChunk`); see the package docstring for the table."""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from vsexp.config.keys import (
    PART_PARAMS,
    decode_cell,
    id_text,
    param,
    pose_part,
)
from vsexp.config.params import PARAMS, STRUCTURAL_KEYS, defaults
from vsexp.config.poses import (
    format_parts,
    format_poses,
    parse_pose,
    parse_poses,
    parts_text,
    pose_of_parts,
    rounded_parts,
    with_parts,
)
from vsexp.config.structure import group_digest
from vsexp.config.sweep.draws import Draws, _choice, _column, _draw, _rng, distinct_codes
from vsexp.config.sweep.parse import _plain
from vsexp.config.sweep.rows import distinct_rows
from vsexp.geometry import se3, targets

if TYPE_CHECKING:
    from vsexp.config.spec import Experiment


@dataclass
class _Block:
    """One factor of the sweep's product: `size` items, and per key one cell per item (a
    random pose's: `draws.Draws`, read like an array (size, 6))."""

    name: str  # "grid", "zip", "random" or "repeats"
    size: int
    cells: dict[str, np.ndarray]
    named: bool  # its keys' values appear in episode ids (grid and zip)


def _same_value(a: Any, b: Any) -> bool:
    try:
        return bool(a == b) and type(a) is type(b)
    except (TypeError, ValueError):
        return False


@dataclass
class EpisodeChunk:
    """Some rows of the episode table as columns: what the runner sends a worker for one chunk.

    Numpy arrays only (they pickle as a few buffers, to a local worker or a Dask one), n rows:

    - keys: `episode_id`, `episode_index`, `group` (n,) each; `seeds` hashes the ids with
      `master_seed` (in the worker: a hash per episode is no work for the parent);
    - settings: each swept `vsexp.config.params` key as the worker runs it: numbers (n,), decoded
      values (n,) objects, a pose (n, 4, 4) matrices;
    - constants: the settings no column sweeps that a worker needs (poses as (4, 4) matrices);
    - stored: the swept columns as the runs table stores them (numbers, text);
    - parts: each pose built of its swept parts: (its base matrices, (4, 4) or (n, 4, 4), and
      {part index: its column in `stored`}); the worker composes it (`poses.with_parts`), as
      the plan's checks did, and makes its matrices and its stored text from the same numbers;
    - texts: each random pose's draws as `poses.rounded_parts` (n, 6), 48 bytes a row: the
      worker composes its matrices (`poses.pose_of_parts`, as `Expansion` would) and writes its
      stored text (`poses.format_parts`, as the sweep wrote it), so the parent, which serves
      every worker, does neither.
    """

    keys: dict[str, np.ndarray]
    master_seed: int
    settings: dict[str, np.ndarray]
    constants: dict[str, Any]
    stored: dict[str, np.ndarray]
    parts: dict[str, tuple[np.ndarray, dict[int, str]]]
    texts: dict[str, np.ndarray] = field(default_factory=dict)
    _made: dict[str, Any] = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return len(self.keys["episode_id"])

    def seeds(self) -> np.ndarray:
        """Per-episode seeds (n,) uint64 (`episode_seeds`)."""
        if "seeds" not in self._made:
            self._made["seeds"] = episode_seeds(self.master_seed, self.keys["episode_id"])
        return self._made["seeds"]

    def rounded_parts(self, pose: str) -> np.ndarray:
        """(n, 6): a pose built of its parts, as `poses.rounded_parts`."""
        if pose not in self._made:
            base, index = self.parts[pose]
            T = with_parts(base, {i: self.stored[k].astype(float) for i, k in index.items()})
            self._made[pose] = rounded_parts(T)
        return self._made[pose]

    def table(self) -> pd.DataFrame:
        """One column per setting key present (swept or not the default), one row per episode;
        a pose key holds a (4, 4) matrix per row: what `batch.run_chunk` takes."""
        n = len(self)
        cols: dict[str, Any] = {}
        for k, v in self.constants.items():  # (text as objects: not converted cell by cell)
            cols[k] = _filled(v, n)
            if cols[k].dtype == object:
                cols[k] = pd.Series(cols[k], dtype=object, copy=False)
        for k, v in self.settings.items():
            cols[k] = _per_row(v) if v.ndim == 3 else v
        for k in self.parts:
            cols[k] = _per_row(pose_of_parts(self.rounded_parts(k), rpy=_rpy))
        for k, drawn in self.texts.items():  # composed here, in the worker, not by the parent
            cols[k] = _per_row(pose_of_parts(drawn, rpy=_rpy))
        return pd.DataFrame(cols, index=pd.RangeIndex(n))

    def stored_columns(self, columns: list[str]) -> dict[str, Any]:
        """The runs table's key and swept `columns` (in that order) as stored, a column each (a
        numpy array; a pose built of parts or drawn at random as its canonical text, an Arrow
        string array, written without a str per row)."""
        data: dict[str, Any] = {"episode_id": self.keys["episode_id"],
                                "episode_index": self.keys["episode_index"],
                                "seed": self.seeds(), "group": self.keys["group"]}
        for k in columns:
            if k in self.parts or k in self.texts:
                data[k] = parts_text(self.rounded_parts(k) if k in self.parts else self.texts[k])
            else:
                data[k] = self.stored[k]
        return data


def episode_seeds(master_seed: int, ids: Any) -> np.ndarray:
    """Per-episode seeds: a hash of the master seed and the episode id."""
    prefix = f"{master_seed}|".encode()
    digests = b"".join([hashlib.blake2b(prefix + str(i).encode(), digest_size=8).digest()
                        for i in ids])  # each the 8 bytes of a little-endian integer
    return np.frombuffer(digests, dtype="<u8").astype(np.uint64)


def _per_row(M: np.ndarray) -> np.ndarray:
    """(n,) objects, row i the (4, 4) view M[i] of matrices (n, 4, 4)."""
    return np.fromiter(M, dtype=object, count=len(M))  # (numpy makes the views: no loop here)


COMPILED_RPY_FROM = 2048
"""Rotations of a chunk's poses from which a worker composes them by the compiled
`kernels.rpy_matrices` (scipy's arithmetic, the same bits: `se3.rpy`), loaded from the cache
(compiled once a machine, about 1 s, the first time a chunk this large runs): scipy takes
1.5 us a rotation, some 12 ms of a chunk of 8192, the kernel a tenth of that."""


def _rpy(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """`se3.rpy` of (n,) angles, by the compiled kernel for a large chunk."""
    if len(roll) < COMPILED_RPY_FROM:
        return se3.rpy(roll, pitch, yaw)
    from vsexp.geometry import kernels

    kernels.rpy_matrices.declare()  # loaded (or compiled once), never run interpreted
    R = np.empty((len(roll), 3, 3))
    kernels.rpy_matrices(np.stack([yaw, pitch, roll], -1), R)
    return se3.from_rt(R, np.zeros(3))


def _filled(v: Any, n: int) -> np.ndarray:
    """A constant as a column of n rows: numbers as numbers, anything else as objects."""
    if isinstance(v, bool | int | float):
        return np.full(n, v)
    out = np.empty(n, dtype=object)
    out.fill(v)
    return out


class Expansion:
    """The episode table of an experiment, without making it: rows are computed when asked for.

    Row r takes item (r // stride_j) % size_j of block j (grid axes in order, the zip block,
    the random block, repeats; the last varies fastest). The sweep's product is never expanded
    into Python objects: `frame` gives parameter columns as numpy arrays (a string column holds
    references to its block's few strings), `rows` gives the full rows of some episodes, with
    their ids and seeds, for one chunk at a time.
    """

    def __init__(self, exp: Experiment) -> None:
        sw = exp.sweep
        self.exp = exp
        self.blocks: list[_Block] = [_Block("grid", len(v), {k: _column(k, v)}, True)
                                     for k, v in sw.grid.items()]
        if sw.zip:
            self.blocks.append(_Block("zip", len(next(iter(sw.zip.values()))),
                                      {k: _column(k, v) for k, v in sw.zip.items()}, True))
        self._codes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._matrices: dict[str, np.ndarray] = {}
        # random poses: their draws' rounded parts, read like a (count, 6) array but made for
        # the rows asked for (`draws.Draws`), as are their text and matrices, a chunk at a time
        self._drawn: dict[str, Draws] = {}
        if sw.random:
            cells = {}
            for k, d in sw.random.items():
                if d["dist"] == "perturb":  # numbers only: no text, no matrices of every draw
                    cells[k] = self._drawn[k] = Draws(d, sw.count, _rng(exp.seed, k))
                    continue
                cells[k] = _draw(k, d, sw.count, exp.seed)
                if d["dist"] == "choice":  # codes from the few values, not from the draws
                    values = _column(k, d["values"])
                    vcodes, uniq = pd.factorize(values)
                    self._codes[k] = (np.asarray(uniq), vcodes[_choice(k, d, sw.count,
                                                                       exp.seed)])
            self.blocks.append(_Block("random", sw.count, cells, False))
        self.blocks.append(_Block("repeats", sw.repeats, {}, False))
        sizes = [b.size for b in self.blocks]
        self.n = math.prod(sizes)
        self.strides = [math.prod(sizes[j + 1:]) for j in range(len(sizes))]
        self.where = {k: j for j, b in enumerate(self.blocks) for k in b.cells}
        self.swept = sw.swept_keys()
        self.columns = sw.columns()
        # poses built of their swept parts (and of their own swept values, if swept too)
        self.derived = list(dict.fromkeys(pose_part(k)[0] for k in self.swept
                                          if k in PART_PARAMS))
        self._memo: dict[str, Any] = {}  # constants, decoded text columns
        self._group_labels: np.ndarray | None = None
        self._group_codes: np.ndarray | None = None

    def __len__(self) -> int:
        return self.n

    def items(self, j: int, pos: np.ndarray) -> np.ndarray:
        """Item of block j at each row position."""
        return (pos // self.strides[j]) % self.blocks[j].size

    def block_of(self, key: str) -> _Block:
        return self.blocks[self.where[key]]

    def cells(self, key: str, pos: np.ndarray) -> np.ndarray:
        """The column `key` at row positions `pos`."""
        if key in self.derived:
            return self._pose_of_parts(key, pos)
        j = self.where[key]
        return self.blocks[j].cells[key][self.items(j, pos)]

    def _pose_of_parts(self, pose: str, pos: np.ndarray) -> np.ndarray:
        """Canonical strings of a pose built from its swept parts (`keys.apply_parts`)."""
        T, inverse = self._parts_poses(pose, pos)
        return np.array(format_poses(T), dtype=object)[inverse]

    def _parts_poses(self, pose: str, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T (m, 4, 4), inverse): the pose built from its parts at rows `pos` is T[inverse],
        each distinct combination of the items involved composed once."""
        parts = {k: pose_part(k)[1] for k in self.swept if k in PART_PARAMS
                 and pose_part(k)[0] == pose}
        js = sorted({self.where[k] for k in parts} | ({self.where[pose]} if pose in self.where
                                                      else set()))
        code = np.zeros(len(pos), dtype=np.int64)
        for j in js:
            code = code * self.blocks[j].size + self.items(j, pos)
        uniq, inverse = np.unique(code, return_inverse=True)
        rep = np.zeros(len(uniq), dtype=np.int64)  # a row position for each combination
        rest = uniq.copy()
        for j in reversed(js):
            rep += (rest % self.blocks[j].size) * self.strides[j]
            rest //= self.blocks[j].size
        T = self._swept_matrices(pose, rep) if pose in self.where else self._base_matrix(pose)
        values = {i: self.cells(k, rep).astype(float) for k, i in parts.items()}
        return with_parts(T, values).reshape(-1, 4, 4), inverse.reshape(-1)

    def n_poses(self, pose: str, pos: np.ndarray) -> int:
        """How many distinct poses (as their canonical text tells them apart) a pose built of
        its parts, or drawn at random, takes at rows `pos`, counted without writing the text."""
        if pose in self._drawn and pose not in self.derived:
            drawn = self._drawn[pose]
            if len(pos) == self.n:  # every row: every draw
                return distinct_rows(drawn)
            return distinct_rows(drawn.take(np.unique(self.items(self.where[pose], pos))))
        T, inverse = self._parts_poses(pose, pos)
        return len(np.unique(rounded_parts(T)[np.unique(inverse)], axis=0))

    def matrices(self, pose: str, pos: np.ndarray) -> np.ndarray:
        """The pose column `pose` at rows `pos` as matrices (len(pos), 4, 4); each block item is
        parsed once."""
        if pose in self.derived:
            T, inverse = self._parts_poses(pose, pos)
            return T[inverse]
        if pose in self.where:
            return self._swept_matrices(pose, pos)
        return np.broadcast_to(self._base_matrix(pose), (len(pos), 4, 4))

    def _base_matrix(self, pose: str) -> np.ndarray:
        """A pose's base value (4, 4), parsed once."""
        key = f"base {pose}"
        if key not in self._matrices:
            self._matrices[key] = parse_pose(self.exp.base[pose] or targets.DESIRED_POSE)
        return self._matrices[key]

    def _swept_matrices(self, pose: str, pos: np.ndarray) -> np.ndarray:
        """A swept pose's own values (before its parts) at rows `pos`, each item parsed once."""
        j = self.where[pose]
        if pose in self._drawn:  # composed from the draws' parts, as their text reads back
            return pose_of_parts(self._drawn[pose][self.items(j, pos)])
        if pose not in self._matrices:
            self._matrices[pose] = parse_poses(self.blocks[j].cells[pose], key=pose)
        return self._matrices[pose][self.items(j, pos)]

    def groups(self) -> tuple[np.ndarray, np.ndarray]:
        """(labels, codes): the structural group of every row as codes into labels (n,),
        read-only, in the smallest integers that hold them."""
        if self._group_codes is None:
            self._group_labels, self._group_codes = self._groups()
        return self._group_labels, self._group_codes

    def _groups(self) -> tuple[np.ndarray, np.ndarray]:
        exp = self.exp
        swept = [k for k in STRUCTURAL_KEYS if k in self.where]

        def digest(values: dict[str, Any]) -> str:
            return group_digest({k: values.get(k, exp.base[k]) for k in STRUCTURAL_KEYS})

        if not swept:  # one group: a code of every row that holds no memory (read, not written)
            return (np.array([digest({})], dtype=object),
                    np.broadcast_to(np.zeros(1, dtype=np.int64), (self.n,)))
        js = sorted({self.where[k] for k in swept})
        code = np.zeros(self.n, dtype=np.int64)
        for j in js:  # per block: items with the same structural values share a code
            item_codes = self.item_codes(j, [k for k in swept if self.where[k] == j])
            code = code * (int(item_codes.max()) + 1) + item_codes[self.items(j, np.arange(
                self.n))]
        codes, _ = pd.factorize(code, sort=False)  # groups in order of first appearance
        first_rows = pd.Series(np.arange(self.n)).groupby(codes, sort=True).first().to_numpy()
        labels = []
        for r in first_rows:
            values = {k: decode_cell(k, self.cells(k, np.array([r]))[0]) for k in swept}
            labels.append(digest(values))
        # codes in the smallest integers that hold them: a byte a row for a few groups, not 8
        return np.array(labels, dtype=object), codes.astype(np.min_scalar_type(-len(labels)))

    def ids(self, pos: np.ndarray) -> np.ndarray:
        """Episode ids (module docstring) at row positions `pos`; each piece of text is written
        once per distinct item among `pos`, not once per episode."""
        pos = np.asarray(pos, dtype=np.int64)
        pieces: list[tuple[str, np.ndarray]] = []
        for j, b in enumerate(self.blocks):
            if b.named:
                items, inverse = np.unique(self.items(j, pos), return_inverse=True)
                for k in b.cells:
                    values = self._values(k)
                    texts = np.array([f"{k}={id_text(_plain(values[i]))}" for i in items],
                                     dtype=object)
                    pieces.append((k, texts[inverse.reshape(-1)]))
        out = [p for _, p in sorted(pieces, key=lambda p: p[0])]
        for j, b in enumerate(self.blocks):
            if b.name in ("random", "repeats"):
                word = "draw" if b.name == "random" else "rep"
                items, inverse = np.unique(self.items(j, pos), return_inverse=True)
                texts = np.array([f"{word}={i}" for i in items.tolist()], dtype=object)
                out.append(texts[inverse.reshape(-1)])
        if len(out) == 1:
            return out[0]
        return np.array([",".join(t) for t in zip(*out, strict=True)], dtype=object)

    def _values(self, key: str) -> Any:
        sw = self.exp.sweep
        return sw.grid[key] if key in sw.grid else sw.zip[key]

    def seeds(self, ids: np.ndarray) -> np.ndarray:
        """Per-episode seeds: a hash of the master seed and the episode id."""
        return episode_seeds(self.exp.seed, ids)

    def frame(self, pos: np.ndarray, categorical: bool = True, keys: list[str] | None = None,
              derived_text: bool = True) -> pd.DataFrame:
        """The plan's view of rows `pos`: episode_index, group and the parameter columns (those
        of `keys` only, if given).

        Text columns are categorical (codes into the block's strings): a plan of millions of
        episodes then holds no per-row Python objects; `categorical=False` gives plain objects.
        `derived_text=False` leaves out each pose built of its parts that is not swept itself,
        and each pose drawn at random, whose text would be written per distinct combination of
        parts or per draw (a chunk's worker writes it; `EpisodeChunk`): a plan then holds no
        per-episode string.
        """
        labels, codes = self.groups()
        pos = np.asarray(pos, dtype=np.int64)
        data = {"episode_index": pos, "group": _text(labels, codes[pos], categorical)}
        for k in self.columns if keys is None else [k for k in self.columns if k in keys]:
            if k in self.derived and not derived_text and k not in self.swept:
                continue
            if k in self.derived:
                T, inverse = self._parts_poses(k, pos)
                uniq, codes = np.unique(np.array(format_poses(T), dtype=str), return_inverse=True)
                data[k] = _text(uniq.astype(object), codes.reshape(-1)[inverse], categorical)
            elif k in self._drawn:  # a string per draw, written here: not in a plan
                if derived_text:
                    text = format_parts(self._drawn[k][self.items(self.where[k], pos)])
                    data[k] = pd.Series(text, dtype=object)
            elif k in self.where and self.block_of(k).cells[k].dtype == object:
                j = self.where[k]
                uniq, inverse = self._categories(k)
                data[k] = _text(uniq, inverse[self.items(j, pos)], categorical)
            else:
                data[k] = self.cells(k, pos)
        return pd.DataFrame(data)

    def _categories(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """(distinct values, code of each item) of a column's block cells."""
        if key not in self._codes and key in self._drawn:  # rows of parts: their texts
            self._codes[key] = distinct_codes(self._drawn[key])
        if key not in self._codes:
            codes, uniq = pd.factorize(self.block_of(key).cells[key])
            self._codes[key] = (np.asarray(uniq), codes)
        return self._codes[key]

    def item_codes(self, j: int, keys: list[str],
                   same: Callable[[str, np.ndarray], np.ndarray] | None = None) -> np.ndarray:
        """A code per item of block j, equal for items whose values of `keys` are equal;
        `same(key, values)` may map a key's distinct values to coarser ones first."""
        code = np.zeros(self.blocks[j].size, dtype=np.int64)
        for k in keys:
            values, codes = self._categories(k)
            if same is not None:
                coarse, values = pd.factorize(same(k, values))
                codes = coarse[codes]
            code, _ = pd.factorize(code * max(1, len(values)) + codes)
        return code

    def chunk(self, pos: np.ndarray) -> EpisodeChunk:
        """Rows `pos` as the columns a worker runs and stores (`EpisodeChunk`): numbers as
        numbers, text decoded once per distinct value, every pose a matrix (each block value
        parsed once) or, for a pose built of parts, its base and its parts' columns."""
        pos = np.asarray(pos, dtype=np.int64)
        labels, codes = self.groups()
        keys = {"episode_id": self.ids(pos), "episode_index": pos, "group": labels[codes[pos]]}
        settings: dict[str, np.ndarray] = {}
        stored: dict[str, np.ndarray] = {}
        parts: dict[str, tuple[np.ndarray, dict[int, str]]] = {}
        texts: dict[str, np.ndarray] = {}
        for k in self.columns:
            if k in self.derived:
                base = (self._swept_matrices(k, pos) if k in self.where
                        else self._base_matrix(k))
                parts[k] = (base, {pose_part(p)[1]: p for p in self.swept
                                   if p in PART_PARAMS and pose_part(p)[0] == k})
                continue
            j = self.where[k]
            items = self.items(j, pos)
            if k in self._drawn:  # its matrices and its text: made from its parts by the worker
                texts[k] = self._drawn[k][items]
                continue
            stored[k] = self.blocks[j].cells[k][items]
            if k not in PARAMS:
                continue  # a pose's part: its pose holds it
            if param(k).kind == "pose":
                settings[k] = self._swept_matrices(k, pos)
            elif stored[k].dtype == object:
                uniq, inverse = self._categories(k)
                settings[k] = self._decoded(k, uniq)[inverse[items]]
            else:
                settings[k] = stored[k]
        return EpisodeChunk(keys, self.exp.seed, settings, self._constants(), stored, parts,
                            texts)

    def _decoded(self, key: str, values: np.ndarray) -> np.ndarray:
        """`decode_cell` of each of a text column's distinct values, as objects (n,), once."""
        if f"decoded {key}" not in self._memo:
            out = np.empty(len(values), dtype=object)
            for i, v in enumerate(values):
                out[i] = decode_cell(key, v)
            self._memo[f"decoded {key}"] = out
        return self._memo[f"decoded {key}"]

    def _constants(self) -> dict[str, Any]:
        """The settings no column sweeps that a worker needs: those whose value is not the
        default (a worker fills the defaults), and every pose that is set, as a matrix."""
        if "constants" not in self._memo:
            base, default = self.exp.base, defaults()
            out: dict[str, Any] = {}
            for k, v in base.items():
                if k in self.columns or k not in PARAMS:
                    continue
                if param(k).kind == "pose":
                    if v is not None:
                        out[k] = parse_pose(v, key=k)
                elif not _same_value(v, default[k]):
                    out[k] = v
            self._memo["constants"] = out
        return self._memo["constants"]

    def rows(self, pos: np.ndarray, index: bool = True) -> pd.DataFrame:
        """Full rows at positions `pos`: episode_id, [episode_index,] seed, group, parameters."""
        pos = np.asarray(pos, dtype=np.int64)
        ids = self.ids(pos)
        frame = self.frame(pos, categorical=False)
        frame.insert(0, "episode_id", ids)
        frame.insert(2 if index else 1, "seed", self.seeds(ids))
        if not index:
            frame = frame.drop(columns="episode_index")
        for k in ("episode_id", "group", *self.columns):  # text columns as str: Parquet-friendly
            if frame[k].dtype == object:
                frame[k] = frame[k].astype(str)
        return frame


def _text(values: np.ndarray, codes: np.ndarray, categorical: bool) -> Any:
    return pd.Categorical.from_codes(codes, values) if categorical else values[codes]


def expansion(exp: Experiment) -> Expansion:
    """The expansion of `exp`, made once per Experiment (it is immutable)."""
    if "expansion" not in exp.cache:
        exp.cache["expansion"] = Expansion(exp)
    return exp.cache["expansion"]


def expand(exp: Experiment) -> pd.DataFrame:
    """The whole episode table of an experiment (module docstring), in deterministic row order:
    for tests and small sweeps; the runner asks `expansion(exp)` for one chunk at a time."""
    ex = expansion(exp)
    return ex.rows(np.arange(len(ex)), index=False)


def episode_params(exp: Experiment, row: Mapping[str, Any]) -> dict[str, Any]:
    """Every PARAMS key for one episode: the base values with the row's parameter columns decoded
    (a pose whose parts are swept has its own column, the pose built of them; a plan's rows,
    which leave that column out, keep its base value)."""
    params = dict(exp.base)
    for k in exp.sweep.columns():
        if k in PARAMS and k in row:
            params[k] = decode_cell(k, row[k])
    return params
