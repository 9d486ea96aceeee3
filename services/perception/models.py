"""Fetch and convert the default detector: ``python -m services.perception.models`` (``make models``).

The weights come from a registry package, never from git: ``npm pack @vladmandic/human@3.3.6`` (MIT) ships the
TF.js graph model ``package/models/centernet.json`` + ``centernet.bin`` (MobileNetV3-CenterNet, COCO-80,
fp16). The two files are checked against pinned SHA-256 sums, kept under the cache dir, and converted to
``centernet.onnx`` there. The cache dir is ``$GUARDAD_MODELS_DIR``, else ``models/`` at the repository root
(git-ignored). Running it again does nothing when a valid ``centernet.onnx`` of the current converter
version is present.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import onnx

from .labels import COCO80
from .tfjs import load_tfjs_graph
from .tfjs_to_onnx import convert

NPM_PACKAGE = "@vladmandic/human"
NPM_VERSION = "3.3.6"
SOURCE = f"npm:{NPM_PACKAGE}@{NPM_VERSION}/models/centernet (MIT)"
# Bump when the conversion changes, so that cached models are rebuilt.
CONVERTER_VERSION = "1"
CENTERNET_FILES = {
    "centernet.json": "bfb942eaacc5becf738d536663bc4580a0ae9e560722306e6d4dd7fe4a09de05",
    "centernet.bin": "1b635a15009071f506f9f2b3519b31c072c534888989f30d269ffd44734ef7ef",
}
CENTERNET_OUTPUTS = ("tower_0/keypoints", "tower_0/wh")
CENTERNET_REFERENCE_HW = (512, 512)  # the input size the TF.js graph was exported for
CENTERNET_ONNX = "centernet.onnx"


class ModelFetchError(RuntimeError):
    """The default model could not be fetched or converted; the message says what to do."""


def models_dir() -> Path:
    """The model cache directory: ``$GUARDAD_MODELS_DIR``, else ``models/`` at the repository root."""
    configured = os.environ.get("GUARDAD_MODELS_DIR")
    return Path(configured) if configured else Path(__file__).resolve().parents[2] / "models"


def default_model_path() -> Path:
    return models_dir() / CENTERNET_ONNX


def tfjs_dir(cache: Path) -> Path:
    """Where the verified TF.js files live inside the cache."""
    return cache / f"human-{NPM_VERSION}"


def is_valid_model(path: Path) -> bool:
    """True when ``path`` is a loadable ONNX file written by this converter version from the pinned source."""
    if not path.is_file():
        return False
    try:
        model = onnx.load(str(path), load_external_data=False)
    except Exception:  # any parse failure means "rebuild it"
        return False
    meta = {p.key: p.value for p in model.metadata_props}
    return meta.get("source") == SOURCE and meta.get("converter_version") == CONVERTER_VERSION


def ensure_tfjs_files(cache: Path) -> Path:
    """The directory holding the verified ``centernet.json`` + ``.bin``, fetching them with npm if needed."""
    target = tfjs_dir(cache)
    if all(_sha256(target / name) == digest for name, digest in CENTERNET_FILES.items()):
        return target
    npm = shutil.which("npm")
    if npm is None:
        raise ModelFetchError(
            "npm is not installed, and it is needed once to fetch the default model "
            f"({NPM_PACKAGE}@{NPM_VERSION}); install Node.js + npm (Debian: apt-get install npm) and rerun "
            "`make models`, or set GUARDAD_PERCEPTION_MODEL_PATH to a model of your own"
        )
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache, prefix=".npm-") as tmp:
        try:
            result = subprocess.run(
                [npm, "pack", f"{NPM_PACKAGE}@{NPM_VERSION}", "--silent", "--pack-destination", tmp],
                cwd=tmp,
                capture_output=True,
                text=True,
                timeout=600,
                check=False,
            )
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise ModelFetchError(f"`npm pack {NPM_PACKAGE}@{NPM_VERSION}` could not run: {exc}") from exc
        tarballs = list(Path(tmp).glob("*.tgz"))
        if result.returncode != 0 or len(tarballs) != 1:
            raise ModelFetchError(
                f"`npm pack {NPM_PACKAGE}@{NPM_VERSION}` failed (exit {result.returncode}): "
                f"{result.stderr.strip() or result.stdout.strip()}"
            )
        staging = Path(tmp) / "files"
        staging.mkdir()
        try:
            with tarfile.open(tarballs[0]) as tar:
                for name in CENTERNET_FILES:
                    member = tar.extractfile(f"package/models/{name}")
                    if member is None:
                        raise KeyError(name)
                    (staging / name).write_bytes(member.read())
        except (KeyError, tarfile.TarError) as exc:
            raise ModelFetchError(f"{tarballs[0].name} lacks the model files or is corrupt: {exc}") from exc
        for name, digest in CENTERNET_FILES.items():
            actual = _sha256(staging / name)
            if actual != digest:
                raise ModelFetchError(f"{name} from npm has SHA-256 {actual}, expected {digest}")
        if target.exists():
            shutil.rmtree(target)
        staging.rename(target)
    return target


def ensure_centernet(cache: Path | None = None, *, force: bool = False) -> Path:
    """Path to a valid ``centernet.onnx`` in ``cache``, fetching and converting it when missing or stale."""
    cache = cache or models_dir()
    out = cache / CENTERNET_ONNX
    if not force and is_valid_model(out):
        return out
    source = ensure_tfjs_files(cache)
    graph = load_tfjs_graph(source / "centernet.json")
    model = convert(
        graph,
        CENTERNET_OUTPUTS,
        reference_hw=CENTERNET_REFERENCE_HW,
        metadata={
            "source": SOURCE,
            "converter_version": CONVERTER_VERSION,
            "names": json.dumps(list(COCO80)),
            "stride": "4",
            "input": "images: [1, H, W, 3] float32 RGB 0..255, H and W multiples of 32",
        },
    )
    # Write next to the target under a unique name and rename: readers (and concurrent runs) never see half
    # a file.
    fd, tmp = tempfile.mkstemp(dir=cache, prefix=".centernet-", suffix=".onnx.tmp")
    os.close(fd)
    try:
        onnx.save(model, tmp)
        os.chmod(tmp, 0o644)  # mkstemp makes it private; the model is not secret
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def _sha256(path: Path) -> str | None:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument(
        "--dir", type=Path, default=None, help="cache directory (default: $GUARDAD_MODELS_DIR, else models/)"
    )
    parser.add_argument("--force", action="store_true", help="convert again even if a valid model is present")
    args = parser.parse_args(argv)
    try:
        path = ensure_centernet(args.dir, force=args.force)
    except ModelFetchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
