"""r2bc: Round-Robin Behavior Cloning — teach a team of robots by demonstrating for one robot at a time.

``__version__`` is written into every folder and file r2bc saves (run folders, policies, buffers, sessions), so
a folder made by one version is never silently continued by another.
"""

import os

__version__ = "0.5.0"

# Batch invariance (r2bc.engine): torch's vectorized CPU kernels for exp, log, sin, ... round the elements they
# take one at a time at a tensor's end otherwise than those they take eight at a time, so an episode's contact
# forces (VMAS's logaddexp) would depend on how many episodes share its batch. The scalar kernels round every
# element alike. It must be chosen before torch is imported; R2BC_VECTORIZED=1 keeps the vectorized ones (faster
# by 10-20%, rows then equal only to the last bits across batchings). r2bc.engine.batch_invariant() says which.
if os.environ.get("R2BC_VECTORIZED") != "1":
    os.environ.setdefault("ATEN_CPU_CAPABILITY", "default")
