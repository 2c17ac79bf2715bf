"""CLIP's byte-level BPE tokenizer: text -> the 77 ids that OpenAI's `clip.tokenize(text, truncate=True)` gives.

Ids: <|startoftext|> (49406), the BPE ids of the cleaned text, <|endoftext|> (49407), then 0 up to 77. A text
longer than 75 BPE ids is cut so that EOT stays the last id. The vocabulary is built from the first 48,894
merges of the BPE file, as CLIP builds it: 256 byte symbols, the same 256 with the end-of-word mark
`</w>`, one symbol per merge, then SOT and EOT (49,408 ids).

Cleaning follows OpenAI's `basic_clean` + `whitespace_clean` + lower-casing with one deviation: OpenAI runs
`ftfy.fix_text` first. Here only the parts of ftfy's default fixes that are plain character rules are done
(NFC normalisation, curly quotes to straight ones); ftfy's mojibake repair, ligature and character-width
fixes and control-character removal are not, so texts that need those can give other ids than OpenAI's.

The BPE file is read from a local path: `load_tokenizer(path)` looks at `path`, then the environment variable
`SEER_JAX_CLIP_VOCAB`, then the file that the open-clip-torch wheel ships (found without importing it).
Accepted files: OpenAI's `bpe_simple_vocab_16e6.txt.gz`, a plain-text merges file (`merges.txt`), a Hugging
Face `tokenizer.json`, or a directory holding one of them (a converted checkpoint keeps it in `tokenizer/`).
"""

from __future__ import annotations

import functools
import gzip
import html
import importlib.util
import json
import os
import re
import unicodedata
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import regex

VOCAB_FILENAME = "bpe_simple_vocab_16e6.txt.gz"
ENV_VAR = "SEER_JAX_CLIP_VOCAB"
CONTEXT_LENGTH = 77
NUM_MERGES = 49152 - 256 - 2  # CLIP uses the first 48,894 merges of the file
SOT, EOT = "<|startoftext|>", "<|endoftext|>"
END_OF_WORD = "</w>"

# The split pattern of CLIP: special tokens, English contractions, letter runs, single digits, other runs.
_SPLIT = regex.compile(r"""<\|startoftext\|>|<\|endoftext\|>|'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+""",
                       regex.IGNORECASE)
_QUOTES = str.maketrans({**{c: "'" for c in "\u2018\u2019\u201a\u201b"}, **{c: '"' for c in "\u201c\u201d\u201e\u201f"}})


class TokenizerError(ValueError):
    """The BPE file is missing, unreadable or not CLIP's, or a text does not fit."""


def byte_symbols() -> dict[int, str]:
    """Byte -> a printable character standing for it (GPT-2/CLIP byte-level BPE).

    Printable Latin-1 bytes stand for themselves; the other 68 bytes take the characters 256, 257, ...
    in byte order. The dict's order (printable ones first) is the order of the first 256 vocabulary ids.
    """
    printable = [*range(ord("!"), ord("~") + 1), *range(ord("\u00a1"), ord("\u00ac") + 1),
                 *range(ord("\u00ae"), ord("\u00ff") + 1)]
    table = {b: chr(b) for b in printable}
    extra = 0
    for b in range(256):
        if b not in table:
            table[b] = chr(256 + extra)
            extra += 1
    return table


def clean_text(text: str) -> str:
    """NFC, straight quotes, HTML entities decoded (twice, as OpenAI), whitespace runs to one space, lower case."""
    text = unicodedata.normalize("NFC", text).translate(_QUOTES)
    text = html.unescape(html.unescape(text)).strip()
    return re.sub(r"\s+", " ", text).strip().lower()


class Tokenizer:
    """CLIP BPE tokenizer. `tokenizer(texts)` -> (N, 77) int32 ids, as `clip.tokenize(texts, truncate=True)`."""

    def __init__(self, merges: Sequence[tuple[str, str]], vocab: dict[str, int] | None = None,
                 context_length: int = CONTEXT_LENGTH, source: str = "merges"):
        if len(merges) < NUM_MERGES:
            raise TokenizerError(f"{source}: has {len(merges)} BPE merges, CLIP's vocabulary needs {NUM_MERGES}")
        merges = [tuple(m) for m in merges[:NUM_MERGES]]
        self._byte_symbols = byte_symbols()
        symbols = list(self._byte_symbols.values())
        tokens = symbols + [s + END_OF_WORD for s in symbols] + ["".join(m) for m in merges] + [SOT, EOT]
        self.encoder = {t: i for i, t in enumerate(tokens)}
        if len(self.encoder) != len(tokens):
            raise TokenizerError(f"{source}: the merges give duplicate vocabulary entries; not a CLIP BPE file")
        if vocab is not None and vocab != self.encoder:
            bad = next((t for t in tokens if vocab.get(t) != self.encoder[t]), None)
            detail = (f"{bad!r} is {vocab.get(bad)} there but {self.encoder[bad]} in CLIP's construction" if bad
                      else f"it has {len(vocab)} entries, CLIP's has {len(self.encoder)}")
            raise TokenizerError(f"{source}: its vocabulary is not the one CLIP builds from its merges: {detail}")
        self.ranks = {m: i for i, m in enumerate(merges)}
        self.context_length = context_length
        self.sot_id, self.eot_id = self.encoder[SOT], self.encoder[EOT]
        self._cache: dict[str, list[str]] = {SOT: [SOT], EOT: [EOT]}

    @property
    def vocab_size(self) -> int:
        return len(self.encoder)

    def _bpe(self, word: str) -> list[str]:
        """One pre-token (already in byte symbols) -> its BPE symbols; the last carries `</w>`.

        Repeatedly merges every occurrence (left to right) of the adjacent pair with the lowest merge rank.
        """
        if word in self._cache:
            return self._cache[word]
        parts = list(word[:-1]) + [word[-1] + END_OF_WORD]
        unranked = len(self.ranks)
        while len(parts) > 1:
            pair = min(zip(parts, parts[1:]), key=lambda p: self.ranks.get(p, unranked))
            if pair not in self.ranks:
                break
            merged, i = [], 0
            while i < len(parts):
                if i + 1 < len(parts) and (parts[i], parts[i + 1]) == pair:
                    merged.append(parts[i] + parts[i + 1])
                    i += 2
                else:
                    merged.append(parts[i])
                    i += 1
            parts = merged
        self._cache[word] = parts
        return parts

    def encode(self, text: str) -> list[int]:
        """The BPE ids of a text, without SOT/EOT."""
        ids = []
        for piece in _SPLIT.findall(clean_text(text)):
            symbols = "".join(self._byte_symbols[b] for b in piece.encode("utf-8"))
            ids.extend(self.encoder[s] for s in self._bpe(symbols))
        return ids

    def __call__(self, texts: str | Iterable[str], truncate: bool = True) -> np.ndarray:
        """texts -> (N, context_length) int32: SOT, ids, EOT, zeros. `truncate=False` refuses texts that do not fit."""
        texts = [texts] if isinstance(texts, str) else list(texts)
        out = np.zeros((len(texts), self.context_length), np.int32)
        for row, text in enumerate(texts):
            if not isinstance(text, str):
                raise TokenizerError(f"text {row} is a {type(text).__name__}, not a str")
            ids = [self.sot_id, *self.encode(text), self.eot_id]
            if len(ids) > self.context_length:
                if not truncate:
                    raise TokenizerError(f"text {row} has {len(ids)} tokens with SOT/EOT, more than the context "
                                         f"length {self.context_length}: {text[:60]!r}...")
                ids = ids[:self.context_length - 1] + [self.eot_id]
            out[row, :len(ids)] = ids
        return out


# ---- the BPE file ----------------------------------------------------------------------------------------

def _open_clip_vocab() -> Path | None:
    spec = importlib.util.find_spec("open_clip")  # locates the package without importing it (it needs torchvision)
    for location in (spec.submodule_search_locations or []) if spec else []:
        candidate = Path(location) / VOCAB_FILENAME
        if candidate.is_file():
            return candidate
    return None


def find_vocab(path: str | os.PathLike | None = None) -> Path:
    """The BPE file to use: `path`, else $SEER_JAX_CLIP_VOCAB, else open-clip-torch's packaged copy."""
    if path is not None:
        p = Path(path).expanduser()
        if not p.exists():
            raise TokenizerError(f"CLIP BPE vocabulary {p} does not exist")
        return p
    if os.environ.get(ENV_VAR):
        p = Path(os.environ[ENV_VAR]).expanduser()
        if not p.exists():
            raise TokenizerError(f"${ENV_VAR} points to {p}, which does not exist")
        return p
    found = _open_clip_vocab()
    if found is None:
        raise TokenizerError(
            f"no CLIP BPE vocabulary found: pass a path, set ${ENV_VAR} to a {VOCAB_FILENAME} (or merges.txt / "
            f"tokenizer.json), or install the file with `pip install --no-deps open-clip-torch`")
    return found


def vocab_file_in(directory: str | os.PathLike) -> Path | None:
    """The BPE file a directory holds (a converted checkpoint keeps it in `tokenizer/`), or None."""
    d = Path(directory)
    for name in (VOCAB_FILENAME, f"tokenizer/{VOCAB_FILENAME}", "merges.txt", "tokenizer.json"):
        if (d / name).is_file():
            return d / name
    return None


def _merge_lines(lines: list[str], source: str) -> list[tuple[str, str]]:
    if lines and "#version" in lines[0]:
        lines = lines[1:]
    lines = [line for line in lines if line.strip()]  # trailing newlines
    merges = []
    for n, line in enumerate(lines[:NUM_MERGES]):
        pair = line.split()
        if len(pair) != 2:
            raise TokenizerError(f"{source}: merge {n + 1} is not a BPE merge ('a b'): {line[:40]!r}")
        merges.append((pair[0], pair[1]))
    return merges


def read_bpe(path: str | os.PathLike) -> tuple[list[tuple[str, str]], dict[str, int] | None]:
    """(merges, vocabulary or None) from a BPE file or a directory holding one."""
    p = Path(path).expanduser()
    if p.is_dir():
        found = vocab_file_in(p)
        if found is None:
            raise TokenizerError(f"{p} holds no CLIP BPE vocabulary ({VOCAB_FILENAME}, tokenizer/{VOCAB_FILENAME}, "
                                 f"merges.txt or tokenizer.json)")
        p = found
    try:
        if p.suffix == ".json":
            model = json.loads(p.read_text("utf-8")).get("model", {})
            if model.get("type") != "BPE" or model.get("end_of_word_suffix") != END_OF_WORD:
                raise TokenizerError(f"{p}: not a CLIP BPE tokenizer.json (model type {model.get('type')!r}, "
                                     f"end-of-word suffix {model.get('end_of_word_suffix')!r})")
            merges = [tuple(m.split(" ")) if isinstance(m, str) else tuple(m) for m in model.get("merges", [])]
            return _merge_lines([" ".join(m) for m in merges], str(p)), model.get("vocab")
        raw = p.read_bytes()
        text = gzip.decompress(raw).decode("utf-8") if raw[:2] == b"\x1f\x8b" else raw.decode("utf-8")
    except (OSError, EOFError, UnicodeDecodeError, json.JSONDecodeError, gzip.BadGzipFile) as e:
        raise TokenizerError(f"cannot read the CLIP BPE vocabulary {p}: {e}") from None
    return _merge_lines(text.split("\n"), str(p)), None


def write_vocab(directory: str | os.PathLike, merges: Sequence[tuple[str, str]]) -> Path:
    """Write the merges as `directory/bpe_simple_vocab_16e6.txt.gz` (OpenAI's format) and return its path."""
    out = Path(directory) / VOCAB_FILENAME
    out.parent.mkdir(parents=True, exist_ok=True)
    body = "#version: 0.2\n" + "\n".join(f"{a} {b}" for a, b in merges[:NUM_MERGES]) + "\n"
    out.write_bytes(gzip.compress(body.encode("utf-8"), mtime=0))
    return out


@functools.lru_cache(maxsize=8)
def _load(resolved: Path) -> Tokenizer:
    merges, vocab = read_bpe(resolved)
    return Tokenizer(merges, vocab, source=str(resolved))


def load_tokenizer(path: str | os.PathLike | None = None) -> Tokenizer:
    """The CLIP tokenizer from `path` / $SEER_JAX_CLIP_VOCAB / open-clip-torch's file (see `find_vocab`)."""
    return _load(find_vocab(path).resolve())


__all__ = ["Tokenizer", "TokenizerError", "load_tokenizer", "find_vocab", "read_bpe", "write_vocab", "vocab_file_in",
           "clean_text", "VOCAB_FILENAME", "ENV_VAR", "CONTEXT_LENGTH"]
