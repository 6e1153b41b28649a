"""Hugging Face plumbing for the text guidances: cache paths, offline detection, loading through
diffusers ``from_pretrained`` with specific, actionable errors, and the on-disk prompt-embedding
cache.

Everything reads the environment at call time (``HF_HOME``, ``HF_HUB_CACHE``, ``HF_HUB_OFFLINE``),
so a test or a user can point it elsewhere without re-importing ``huggingface_hub``.
"""

from __future__ import annotations

import gc
import hashlib
import os
from pathlib import Path
from typing import Any, Callable

import torch

from radmesh.atomic import atomic_write
from radmesh.errors import GuidanceUnavailable

TEXT_EXTRA_HINT = ('the text guidances need the [text] extra: pip install "radmesh[text]" '
                   "(diffusers, transformers, sentencepiece, accelerate, huggingface_hub)")

GATED_PREFIXES = ("DeepFloyd/",)


def require_text_extra() -> None:
    """Raise ``GuidanceUnavailable`` naming the missing package if the [text] extra is absent."""
    for mod in ("diffusers", "transformers", "huggingface_hub", "sentencepiece", "accelerate"):
        try:
            __import__(mod)
        except ImportError as e:
            raise GuidanceUnavailable(f"python package {mod!r} is missing ({e}); {TEXT_EXTRA_HINT}") from None


def hf_home() -> Path:
    """``$HF_HOME``, else ``$XDG_CACHE_HOME/huggingface``, else ``~/.cache/huggingface``."""
    if os.environ.get("HF_HOME"):
        return Path(os.environ["HF_HOME"]).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "huggingface"


def hub_cache_dir() -> Path:
    """The model cache: ``$HF_HUB_CACHE`` (or ``$HUGGINGFACE_HUB_CACHE``), else ``hf_home()/hub``."""
    for var in ("HF_HUB_CACHE", "HUGGINGFACE_HUB_CACHE"):
        if os.environ.get(var):
            return Path(os.environ[var]).expanduser()
    return hf_home() / "hub"


def is_offline() -> bool:
    """True when ``HF_HUB_OFFLINE`` (or ``TRANSFORMERS_OFFLINE``) is set to a true value."""
    return any(os.environ.get(v, "").strip().lower() in ("1", "true", "yes", "on")
               for v in ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE"))


def default_embedding_cache_dir() -> Path:
    """Prompt-embedding cache: ``$RADMESH_CACHE/prompt-embeds``, else ``$HF_HOME/radmesh/prompt-embeds``
    when ``HF_HOME`` is set, else ``~/.cache/radmesh/prompt-embeds``."""
    if os.environ.get("RADMESH_CACHE"):
        return Path(os.environ["RADMESH_CACHE"]).expanduser() / "prompt-embeds"
    if os.environ.get("HF_HOME"):
        return Path(os.environ["HF_HOME"]).expanduser() / "radmesh" / "prompt-embeds"
    return Path.home() / ".cache" / "radmesh" / "prompt-embeds"


def download_command(kind: str) -> str:
    return f"radmesh models download {kind}"


def _licence_text(repo: str) -> str:
    return (f"{repo} is a gated model: open https://huggingface.co/{repo} and accept its licence "
            "(each DeepFloyd IF model, e.g. IF-I-XL and IF-II-L, has its own gate), then log in with "
            "`hf auth login` (older clients: `huggingface-cli login`) or set HF_TOKEN to a read token")


def translate_error(exc: BaseException, repo: str, kind: str) -> GuidanceUnavailable:
    """Turn a loading failure into a ``GuidanceUnavailable`` that says what to do."""
    name = type(exc).__name__
    text = str(exc)
    low = text.lower()
    if isinstance(exc, torch.OutOfMemoryError) or "out of memory" in low:
        return GuidanceUnavailable(oom_message(kind, text))
    if isinstance(exc, ImportError):
        return GuidanceUnavailable(f"cannot import what {repo} needs ({text}); {TEXT_EXTRA_HINT}")
    if name == "GatedRepoError" or "gated" in low or "restricted" in low or " 403" in low or "401" in low \
            or "authorized list" in low:
        return GuidanceUnavailable(_licence_text(repo) + f". (Hub said: {name}: {text.splitlines()[0] if text else ''})")
    if name == "RepositoryNotFoundError" or "repository not found" in low:
        return GuidanceUnavailable(f"model {repo!r} does not exist on the Hub (or is private): check the model id "
                                   "option (stage1_model / stage2_model / sd_model) or pass a local folder")
    offline = is_offline()
    if name in ("LocalEntryNotFoundError", "EntryNotFoundError", "OfflineModeIsEnabled") or "cache" in low \
            or "offline" in low or "connect" in low or "resolve" in low or isinstance(exc, (OSError, ValueError)):
        why = "HF_HUB_OFFLINE is set, so nothing is fetched" if offline else "it could not be fetched"
        return GuidanceUnavailable(
            f"model {repo} is not (fully) in the local Hugging Face cache at {hub_cache_dir()} and {why}. "
            f"Download it once with `{download_command(kind)}` (on a machine with network"
            + (", after accepting the licence and logging in" if repo.startswith(GATED_PREFIXES) else "")
            + f"), or point HF_HOME / HF_HUB_CACHE at a cache that has it. ({name}: {text.splitlines()[0] if text else ''})")
    return GuidanceUnavailable(f"loading {repo} failed: {name}: {text}")


def oom_message(kind: str, detail: str = "", offload: str | None = None) -> str:
    """What to try after a CUDA out-of-memory error in guidance ``kind``, given the offload mode in use.

    CSD: ``cpu_offload=True`` keeps one IF UNet on the GPU at a time (it helps when stage II runs);
    ``"sequential"`` streams the weights layer by layer (least memory, slowest). SDS has one UNet,
    which model offload moves off the GPU between its calls; ``"sequential"`` saves more.
    """
    steps = []
    if offload is None:
        steps.append("set cpu_offload=True (guidance.cpu_offload; " + (
            "only one IF UNet is then on the GPU at a time)" if kind == "csd" else
            "the UNet then leaves the GPU between its calls)"))
    if offload != "sequential":
        steps.append("set cpu_offload='sequential' (weights streamed layer by layer: least memory, slowest)")
    if kind == "csd":
        steps.append("use the smaller DeepFloyd/IF-I-M-v1.0 and DeepFloyd/IF-II-M-v1.0 (stage1_model / "
                     "stage2_model), or set stage2_schedule='0' to skip stage II")
    else:
        steps.append("use a smaller SD checkpoint")
    steps.append("render fewer views per batch")
    state = f" with cpu_offload={offload!r}" if offload else ""
    return (f"CUDA ran out of memory in the {kind} guidance{state}. Try: " + "; ".join(steps)
            + f". ({detail.splitlines()[0] if detail else ''})")


def import_pipelines(*names: str) -> tuple[Any, ...]:
    """Import diffusers pipeline classes by name, e.g. ``import_pipelines("IFPipeline")``.

    The IF and Stable Diffusion pipeline modules import transformers' ``CLIPImageProcessor`` (and
    ``SiglipImageProcessor``) for their safety-checker inputs, which radmesh never builds. Without
    torchvision those names resolve to the PIL processors (``CLIPImageProcessorPil``) with a
    warning on every run; they are bound to the PIL classes explicitly here first, which is
    the same class transformers falls back to, so nothing the user needs to act on is printed.
    """
    import sys

    import transformers  # noqa: F401
    from transformers.utils import is_torchvision_available

    if not is_torchvision_available():
        for name in ("CLIPImageProcessor", "SiglipImageProcessor"):
            pil = getattr(sys.modules["transformers"], f"{name}Pil", None)
            # loading a class can swap the lazy module in sys.modules: bind on the one imports read
            lazy = sys.modules["transformers"]
            if pil is not None and name not in vars(lazy):
                setattr(lazy, name, pil)
    import diffusers

    return tuple(getattr(diffusers, n) for n in names)


def module_device(module: Any) -> torch.device:
    """The device of a module's first parameter (the CPU for a module without parameters)."""
    try:
        return next(module.parameters()).device
    except (StopIteration, AttributeError):
        return torch.device("cpu")


def encode_with(text_encoder: Any, run_device: torch.device,
                encode: Callable[[torch.device], list[torch.Tensor]]) -> list[torch.Tensor]:
    """Run a one-off prompt encode with ``text_encoder`` where it is fast; ``encode(device)`` gets
    the device the encoder is on and returns the embeddings.

    On a CUDA run the encoder is moved to the GPU for the encode: nothing else is resident yet (the
    UNets are moved or offloaded afterwards), and the caller frees the encoder right after. If the
    GPU has no room it stays on the host. On the host a float16 encoder is cast to float32 (float16
    matrix products on a CPU are very slow) and every CPU thread is used for the encode.

    Returns
    -------
    list of the tensors ``encode`` returned.
    """
    if run_device.type == "cuda" and module_device(text_encoder) != run_device:
        try:
            text_encoder.to(run_device)
        except torch.OutOfMemoryError:
            text_encoder.to("cpu")
            torch.cuda.empty_cache()
    dev = module_device(text_encoder)
    if dev.type != "cpu":
        return encode(dev)
    if getattr(text_encoder, "dtype", None) == torch.float16:
        text_encoder.to(torch.float32)
    threads = torch.get_num_threads()
    torch.set_num_threads(max(threads, os.cpu_count() or threads))
    try:
        return encode(dev)
    finally:
        torch.set_num_threads(threads)


def pretrained_kwargs(dtype: torch.dtype) -> dict[str, Any]:
    """Common ``from_pretrained`` keyword arguments: fp16 weight files, the run's dtype, the cache
    directory, offline when ``HF_HUB_OFFLINE`` is set."""
    try:  # diffusers >= 0.36 renamed torch_dtype to dtype
        from diffusers.utils import deprecation_utils

        key = "dtype" if hasattr(deprecation_utils, "_resolve_dtype") else "torch_dtype"
    except ImportError:
        key = "torch_dtype"
    kw: dict[str, Any] = {key: dtype, "cache_dir": str(hub_cache_dir())}
    if is_offline():
        kw["local_files_only"] = True
    return kw


def missing_local_path(repo: str) -> None:
    """Raise ``GuidanceUnavailable`` when ``repo`` is written as a filesystem path (absolute, or
    starting with ``./``, ``../`` or ``~``; a Hub id is ``owner/name``) and nothing is there."""
    text = str(repo)
    if text.startswith(("/", "./", "../", "~", "\\")) or (len(text) > 2 and text[1] == ":"):
        p = Path(text).expanduser()
        if not p.exists():
            raise GuidanceUnavailable(f"the model path {text} does not exist: pass an existing local model "
                                      "folder or a Hub model id (owner/name)")


def load_pretrained(cls: Any, repo: str, kind: str, *, variant: str | None = "fp16", **kw: Any) -> Any:
    """``cls.from_pretrained(repo, variant=..., **kw)``; if the fp16 variant is missing from a repo
    that is otherwise present, retry without a variant. Failures become ``GuidanceUnavailable``;
    a ``repo`` written as a path (``/…``, ``./…``, ``~/…``) that does not exist says so."""
    missing_local_path(repo)
    try:
        try:
            return cls.from_pretrained(repo, variant=variant, **kw)
        except ValueError as e:  # "You are trying to load the model files of the `variant=fp16`..."
            if variant is None or "variant" not in str(e):
                raise
            return cls.from_pretrained(repo, **kw)
    except GuidanceUnavailable:
        raise
    except Exception as e:  # noqa: BLE001 - every loading failure gets an actionable message
        raise translate_error(e, repo, kind) from e


def cached_snapshot(repo: str) -> Path | None:
    """The local snapshot folder of ``repo`` if it is in the cache (no network), else None.
    A local directory path is returned as is."""
    p = Path(repo).expanduser()
    if p.is_dir():
        return p
    try:
        from huggingface_hub import snapshot_download

        return Path(snapshot_download(repo, cache_dir=str(hub_cache_dir()), local_files_only=True))
    except Exception:  # noqa: BLE001 - any failure means "not cached"
        return None


def free_module(obj: Any, attr: str) -> None:
    """Drop ``obj.attr`` (e.g. a pipeline's T5 encoder) and release its memory."""
    if getattr(obj, attr, None) is not None:
        try:
            obj.register_modules(**{attr: None})
        except Exception:  # noqa: BLE001 - plain objects have no register_modules
            setattr(obj, attr, None)
    gc.collect()
    if torch.cuda.is_available():
        torch.cuda.empty_cache()


class EmbeddingCache:
    """Prompt embeddings on disk, one ``.pt`` file per (model key, text), written atomically.

    Example
    -------
    >>> cache = EmbeddingCache("/tmp/emb")                       # doctest: +SKIP
    >>> e = cache.get_or_compute("DeepFloyd/IF-I-XL-v1.0", ["a cow", ""], encode)   # doctest: +SKIP
    """

    def __init__(self, directory: str | Path | None = None) -> None:
        self.directory = Path(directory).expanduser() if directory is not None else default_embedding_cache_dir()

    def path(self, model_key: str, text: str) -> Path:
        h = hashlib.sha256(f"{model_key}\n{text}".encode("utf-8")).hexdigest()[:40]
        return self.directory / f"{h}.pt"

    def get(self, model_key: str, text: str) -> torch.Tensor | None:
        p = self.path(model_key, text)
        if not p.is_file():
            return None
        try:
            d = torch.load(p, map_location="cpu", weights_only=True)
        except Exception:  # noqa: BLE001 - a corrupt cache entry is recomputed
            return None
        if d.get("model") != model_key or d.get("text") != text:
            return None
        return d["embeds"]

    def put(self, model_key: str, text: str, embeds: torch.Tensor) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        p = self.path(model_key, text)
        entry = {"model": model_key, "text": text, "embeds": embeds.detach().float().cpu()}
        atomic_write(p, lambda fh: torch.save(entry, fh))

    def has_all(self, model_key: str, texts: list[str]) -> bool:
        return all(self.get(model_key, t) is not None for t in texts)

    def get_or_compute(self, model_key: str, texts: list[str],
                       encode: Callable[[list[str]], list[torch.Tensor]]) -> list[torch.Tensor]:
        """Cached embeddings for ``texts``; the missing ones are computed with one ``encode`` call
        (which receives only the missing texts) and stored."""
        found = {t: self.get(model_key, t) for t in texts}
        missing = [t for t in dict.fromkeys(texts) if found[t] is None]
        if missing:
            for t, e in zip(missing, encode(missing)):
                self.put(model_key, t, e)
                found[t] = e.detach().float().cpu()
        return [found[t] for t in texts]
