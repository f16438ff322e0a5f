"""The ``arkit`` method: tracked ARKit coefficients → controls matched by name (``naming``) through an
editable mapping table (``mapping``), with neutral calibration and per-region expressiveness."""
from . import method  # noqa: E402,F401  (registers the method)
