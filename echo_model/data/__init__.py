"""Data sources, all producing InteractionSequence in intergen22 (see spec.load).

Import the light pieces from here; source modules (sbu, intergen, bvh, synthetic) are loaded
lazily by ``spec.load`` from a spec string such as ``sbu?split=test`` or ``synthetic?n=200``.
"""

from echo_model.data.resample import resample
from echo_model.data.spec import SpecError, load, load_many
from echo_model.data.types import InteractionSequence
from echo_model.data.windows import Windows, make_windows

__all__ = ["InteractionSequence", "SpecError", "Windows", "load", "load_many", "make_windows", "resample"]
