"""Retargeting methods, one package each (``arkit``: name-matched blendshapes; ``exprgen``: learned
human expression → character controls; ``cmlp``: primary → secondary character; ``cyclegan``: face image → position map → mesh → keys). Each registers
itself with ``addon.retarget.core`` when imported; ``load_all()`` imports every one."""
import importlib

METHOD_PACKAGES = ("arkit", "exprgen", "cyclegan")


def load_all() -> None:
    for name in METHOD_PACKAGES:
        importlib.import_module(f"{__name__}.{name}")
