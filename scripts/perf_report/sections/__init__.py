"""The parts of a class's section, one module per topic, and the order they render in.

A part takes the View (render.view) and returns its lines, headings at `##` and `###`, and
nothing when its step's results are missing; `render.section` demotes and tags its headings. A
new part (such as a section from a new results key) is one such function, listed in SECTIONS at
its place.
"""

from .closing import _levers, _not_measured, _reproduce
from .int8 import _int8, _quant
from .memory import _first_frame, _memory, _orchestration, _size
from .openvino import _accuracy, _openvino, _ov_kernels, _weights
from .pytorch import _pytorch
from .setup import _setup
from .stages import _flops, _gemm, _profiles, _stages
from .targets import _targets

SECTIONS = (
    _setup,
    _targets,
    _stages,
    _gemm,
    _pytorch,
    _memory,
    _first_frame,
    _orchestration,
    _size,
    _levers,
    _int8,
    _quant,
    _openvino,
    _weights,
    _ov_kernels,
    _accuracy,
    _profiles,
    _flops,
    _reproduce,
    _not_measured,
)
