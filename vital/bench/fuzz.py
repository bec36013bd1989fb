"""`vital bench fuzz-bags`: mutated copies of real episode bags through everything that reads bags.

Each copy of a real episode gets one mutation (``MUTATIONS``): bits flipped in the MCAP, the MCAP cut
at a random offset (with or without its metadata.yaml), an MCAP chunk dropped or duplicated,
metadata.yaml with a field missing, of the wrong type or not YAML, a zero-length MCAP or
metadata.yaml. Then, in a worker process with a time limit (a hang or a crash of the worker is an
outcome, counted, and the next copy gets a fresh worker):

- loader: `vital.data.dataset.load_episodes` on the copy's folder: "loaded" or "skipped" (named on
  stderr with its reason);
- recover: what `vital bags --recover --check` does: an unfinished bag recovered ("recovered") or
  not ("not recoverable": IncompleteEpisode, named); a finished one read whole ("finished") or
  named as damaged ("damaged (named)");
- replay: what replay_node reads before it plays (bags.read_episode): "read", or "refused" (a
  ValueError naming the bag, which replay_node turns into its one-line exit 2).

Any other exception is "error: <type>" (a bug: the reader let something through unnamed). The counts
by mutation and outcome are the report.
"""

from __future__ import annotations

import contextlib
import io
import multiprocessing
import random
import shutil
import struct
import tempfile
from pathlib import Path

import yaml

from ..data.dataset import Preprocessing, load_episodes
from ..io import bags

MCAP_MAGIC = b"\x89MCAP0\r\n"
CHUNK_OPCODE = 0x06


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of each top-level MCAP record after the magic, as far as they parse."""
    out, at = [], len(MCAP_MAGIC)
    while at + 9 <= len(data):
        opcode, length = data[at], struct.unpack_from("<Q", data, at + 1)[0]
        end = at + 9 + length
        if end > len(data):
            break
        out.append((opcode, at, end))
        at = end
    return out


def _mcap(folder: Path) -> Path:
    return next(folder.glob("*.mcap"))


def _bitflip(folder: Path, rng: random.Random) -> str:
    path = _mcap(folder)
    data = bytearray(path.read_bytes())
    flips = rng.randint(1, 64)
    for _ in range(flips):
        i = rng.randrange(len(data))
        data[i] ^= 1 << rng.randrange(8)
    path.write_bytes(bytes(data))
    return f"{flips} bits"


def _truncate(folder: Path, rng: random.Random) -> str:
    path = _mcap(folder)
    data = path.read_bytes()
    cut = rng.randrange(len(data))
    path.write_bytes(data[:cut])
    unfinished = rng.random() < 0.5  # a recorder killed mid-episode leaves no metadata.yaml
    if unfinished:
        (folder / "metadata.yaml").unlink()
    return f"at {cut} of {len(data)}" + (", no metadata.yaml" if unfinished else "")


def _chunk(folder: Path, rng: random.Random, duplicate: bool) -> str:
    path = _mcap(folder)
    data = path.read_bytes()
    chunks = [(start, end) for opcode, start, end in _records(data) if opcode == CHUNK_OPCODE]
    start, end = rng.choice(chunks)
    path.write_bytes(data[:end] + data[start:end] + data[end:] if duplicate else data[:start] + data[end:])
    return f"chunk at {start} of {len(chunks)}"


def _metadata(folder: Path, rng: random.Random) -> str:
    path = folder / "metadata.yaml"
    doc = yaml.safe_load(path.read_text())
    info = doc["rosbag2_bagfile_information"]
    kind = rng.choice(["missing", "wrong type", "not yaml"])
    key = rng.choice(sorted(info))
    if kind == "missing":
        del info[key]
    elif kind == "wrong type":
        info[key] = rng.choice(["seven", -1, None, [1, 2], {"x": 1}])
    else:
        path.write_text("rosbag2_bagfile_information: [unclosed\n  : - {")
        return kind
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return f"{key} {kind}"


def _zero(folder: Path, rng: random.Random) -> str:
    path = rng.choice([_mcap(folder), folder / "metadata.yaml"])
    path.write_bytes(b"")
    return f"{path.name} empty"


MUTATIONS = {
    "bitflip": _bitflip,
    "truncate": _truncate,
    "chunk_drop": lambda f, rng: _chunk(f, rng, duplicate=False),
    "chunk_dup": lambda f, rng: _chunk(f, rng, duplicate=True),
    "metadata": _metadata,
    "zero_length": _zero,
}


def _read_everything(folder: str, prep: Preprocessing) -> dict:
    """The three readers on one mutated episode folder (``root/task/episode_0000``); their outcomes."""
    path = Path(folder)
    outcome = {}
    stderr = io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr):
            load_episodes(path.parent, prep, cache_dir=path.parent.parent / "cache")
        outcome["loader"] = "loaded"
    except ValueError as error:
        if not str(error).startswith("no usable episode bags"):
            raise
        outcome["loader"] = "skipped"  # named on stderr, with the reason
        outcome["loader_said"] = stderr.getvalue().strip().splitlines()[0][:200]
    except Exception as error:  # noqa: BLE001 - the finding
        outcome["loader"] = f"error: {type(error).__name__}"
    try:
        if not bags.scan(path.parent)["finished"]:
            bags.recover(path)
            outcome["recover"] = "recovered"
        else:
            outcome["recover"] = "finished" if bags.damage(path) is None else "damaged (named)"
    except bags.IncompleteEpisode:
        outcome["recover"] = "not recoverable"
    except Exception as error:  # noqa: BLE001 - the finding
        outcome["recover"] = f"error: {type(error).__name__}"
    try:
        bags.read_episode(path)
        outcome["replay"] = "read"
    except ValueError as error:  # IncompleteEpisode, DamagedBag: replay_node's one-line exit 2
        outcome["replay"] = "refused"
        outcome["replay_said"] = str(error).splitlines()[0][:200]
    except Exception as error:  # noqa: BLE001 - the finding
        outcome["replay"] = f"error: {type(error).__name__}"
    return outcome


def _in_worker(folder: str, prep: Preprocessing, timeout_s: float) -> dict:
    """``_read_everything`` in a forked process: its outcome, or "hang" / "crash" for every reader."""
    context = multiprocessing.get_context("fork")
    receive, send = context.Pipe(duplex=False)
    worker = context.Process(target=lambda: send.send(_read_everything(folder, prep)), daemon=True)
    worker.start()
    send.close()  # the worker holds the only sending end: its death reads as end of file
    outcome, kind = None, "hang"
    if receive.poll(timeout_s):
        try:
            outcome = receive.recv()
        except EOFError:
            kind = "crash"  # died without an answer (a signal, a fault in a decoder)
    worker.join(5.0)
    if worker.is_alive():
        worker.kill()
        worker.join()
    return outcome or {reader: kind for reader in READERS}


READERS = ("loader", "recover", "replay")


def fuzz_bags(sources: list[Path], copies: int, seed: int = 0, timeout_s: float = 120.0, progress: bool = True) -> dict:
    """``copies`` mutated copies of the episode bags ``sources`` (round robin over mutations)."""
    from tqdm import tqdm

    rng = random.Random(seed)
    prep = Preprocessing(image_size=(48, 64), tactile_size=(48, 64))
    work = Path(tempfile.mkdtemp(prefix="vital_fuzz_"))
    counts: dict[str, dict[str, dict[str, int]]] = {}
    findings = []
    names = list(MUTATIONS)
    try:
        for i in tqdm(range(copies), desc="fuzz bags", disable=not progress):
            name = names[i % len(names)]
            copy = work / f"copy_{i:04d}" / "task" / "episode_0000"
            shutil.copytree(rng.choice(sources), copy)
            detail = MUTATIONS[name](copy, rng)
            outcome = _in_worker(str(copy), prep, timeout_s)
            for reader in READERS:
                by_outcome = counts.setdefault(reader, {}).setdefault(name, {})
                by_outcome[outcome[reader]] = by_outcome.get(outcome[reader], 0) + 1
            if any(outcome[r].startswith(("error", "hang", "crash")) for r in READERS):
                findings.append({"copy": i, "mutation": name, "detail": detail, **outcome})
            shutil.rmtree(work / f"copy_{i:04d}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {"copies": copies, "sources": [str(s) for s in sources], "outcomes": counts, "findings": findings}
