"""Many flights over seeds and parameters: the sweep file, execution on a local pool or Ray, the table, plots; example sweeps in ``examples/``."""
