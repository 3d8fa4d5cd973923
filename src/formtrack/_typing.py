"""Shape aliases used in type hints across formtrack.

Arrays are float64 unless stated. Leading ``...`` dimensions are batch
dimensions (time samples, ensemble members) that every vectorised function
carries through unchanged.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
import numpy.typing as npt

FloatArray: TypeAlias = npt.NDArray[np.float64]
IntArray: TypeAlias = npt.NDArray[np.intp]

#: Positions or velocities of every agent, shape ``(..., n, 2)``.
AgentVectors: TypeAlias = FloatArray
#: Edge index pairs ``(i, j)``, shape ``(E, 2)``.
EdgeIndex: TypeAlias = IntArray
#: Listed triangles ``(i, j, k)``, shape ``(T, 3)``.
TripletIndex: TypeAlias = IntArray
#: A flat closed-loop state vector, shape ``(2 n + 2 n2,)``.
StateVector: TypeAlias = FloatArray
