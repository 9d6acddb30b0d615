"""r2bc: Round-Robin Behavior Cloning — teach a team of robots by demonstrating for one robot at a time.

``__version__`` is written into every folder and file r2bc saves (run folders, policies, buffers, sessions), so
a folder made by one version is never silently continued by another.
"""

__version__ = "0.4.1"
