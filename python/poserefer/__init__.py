"""PoseRefer's wire contract in Python: every message kind with the Rust decoder's validation
(`poserefer.wire`), the pipeline's topics, graph and names as the Rust runtime has them
(`poserefer.pipeline`, from the generated `pipeline.toml`), and `Source` and `Listener`, which
stand in for a stage and read a topic on iceoryx2 (one host, `pip install './python[iceoryx2]'`)
or Zenoh (across hosts, `pip install './python[zenoh]'`).

See `python/README.md` in the repository, and `python -m poserefer --help`.
"""

from . import pipeline, wire
from .source import IOX, ZENOH, Listener, Source, instance_id, word_timings

__version__ = "0.3.0"

__all__ = ["wire", "pipeline", "Source", "Listener", "IOX", "ZENOH", "instance_id", "word_timings", "TlsFiles"]


def __getattr__(name):
    # `poserefer.TlsFiles` without importing zenoh for those who do not use it.
    if name == "TlsFiles":
        from .zen import TlsFiles

        return TlsFiles
    raise AttributeError(name)
