"""ExprGen and C-MLP retarget methods (seed thesis ch. 6): drive any character by what its controls do.

``library`` (pose library + character landmark files), ``features`` (the geometric features both
sides share), ``learn`` (retrieval, geometry critic, MLP / C-MLP in numpy), ``model`` (training a
character's model from its library and the human bank), ``method`` (the registered methods).
"""
from . import method  # noqa: F401  (registers exprgen and cmlp)
