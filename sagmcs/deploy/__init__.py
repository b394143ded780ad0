"""Deploying a policy outside torch: the acting network as an ONNX file with its model card
(:mod:`sagmcs.deploy.onnx_export`), run by onnxruntime behind the actor interface the rollout
code uses (:mod:`sagmcs.deploy.onnx_policy`), and its on-board latency (:mod:`sagmcs.bench.onboard`).

``onnx``, ``onnxscript`` and ``onnxruntime`` (the ``deploy`` extra) are imported only by the
functions that need them, so the rest of sagmcs works without them.
"""

from sagmcs.files import CheckpointError

#: ``format`` of the model card in an exported file's ONNX ``metadata_props``.
ONNX_FORMAT = "sagmcs-onnx-policy-v1"

#: Model inputs in the order of the ONNX graph's inputs (``hidden`` only for recurrent models).
INPUT_NAMES = ("local", "satellite", "satellite_cell", "self", "adjacency", "hidden")

#: The note the docs and the file's metadata carry: the graph policy is size-free.
SIZE_FREE = ("num_envs and num_uavs are dynamic axes: the parameters are shared by every UAV and "
             "the attention runs over whatever neighbours the adjacency gives, so the file runs "
             "on any swarm size; the window, satellite map and station count are fixed by "
             "the config it was trained with")


def is_onnx(path) -> bool:
    """Whether a policy argument names an ONNX file (by its suffix)."""
    return str(path).lower().endswith(".onnx")


class OnnxError(CheckpointError):
    """An ONNX policy file cannot be written or read (a missing package, a file that is not a
    sagmcs ONNX policy); reported as one line, exit status 2."""


def require(*modules: str) -> None:
    """Refuse with one line naming what is missing when a module of the deploy extra is."""
    import importlib.util
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise OnnxError(f"onnx: this needs {', '.join(missing)}, which is not installed (pip "
                        "install 'sagmcs[deploy]')")
