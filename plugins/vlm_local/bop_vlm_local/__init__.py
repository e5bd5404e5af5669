"""bop-vlm-local: an Annotator over a local transformers image-text-to-text model.

Select it as annotator ``vlm-local`` (``bop_core.plugins.load_backend("annotator",
"vlm-local", model=...)``); see :class:`bop_vlm_local.annotator.LocalVLMAnnotator`.
Importing this package does not import torch or transformers.
"""

from bop_vlm_local.config import LocalVLMConfig

__all__ = ["LocalVLMConfig"]
