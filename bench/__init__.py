"""shapebench: a benchmarking harness for 3D shape descriptors and correspondence.

The package root is deliberately light: ``import shapebench`` imports numpy and the
standard library only (no torch, no pymeshlab). Subpackages, bottom layer first
(ARCHITECTURE.md):

- :mod:`shapebench.core`: the plugin model, configuration keys, paths, task execution.
- :mod:`shapebench.geometry`: meshes (:class:`Shape`), Laplacians, spectra, geodesics, cache.
- :mod:`shapebench.datasets`: dataset loaders with ground-truth correspondence.
- :mod:`shapebench.descriptors`: the descriptor interface, registry and built-ins.
- :mod:`shapebench.matching`: matchers and metrics.
- :mod:`shapebench.evaluation`: configuration, pairs, metrics, protocols, a cell's two stages.
- :mod:`shapebench.kinds`: the table of component kinds, conformance suites, scaffolds.
- :mod:`shapebench.run`: plans, fits and cells on workers, run directories.
- :mod:`shapebench.reports`: figures and HTML/Markdown reports.
- :mod:`shapebench.cli`: the ``shapebench`` command.
"""

from shapebench._version import __version__

__all__ = ["__version__"]
