"""The error every bad input raises: it names the dataset, the episode and the key."""

from __future__ import annotations


class DataError(ValueError):
    """Bad input data. `str(e)` reads "dataset 'droid' episode 17 (file ...) key steps/action: <what>"."""

    def __init__(self, dataset: str, episode: str | int | None, key: str | None, message: str):
        self.dataset, self.episode, self.key, self.message = dataset, episode, key, message
        where = f"dataset {dataset!r}"
        if episode is not None:
            where += f" episode {episode}"
        if key:
            where += f" key {key}"
        super().__init__(f"{where}: {message}")


class CorruptRecordError(DataError):
    """A TFRecord whose framing or CRC is wrong. `path` is the file, `offset` the byte where the record starts."""

    def __init__(self, dataset: str, episode: str | int | None, path: str, offset: int, message: str):
        self.path, self.offset = path, offset
        super().__init__(dataset, episode, "record", f"{path}: record at byte {offset}: {message}")
