"""Figures from compact scores: learning curves (`curves`), the 3-D PCA phase space of paper
Figure 2 (`phase_space`), the energy alignment of Figure 3 (`alignment`), energy against return
(`energy_return`), and every one of a selection (`writer`), each saved by `save.save_figure`.

Figures are drawn on `matplotlib.figure.Figure` objects with an Agg canvas, so no GUI backend or
pyplot state is involved (headless machines). A method has one colour in every figure
(`catalog.method_colour`), and methods appear in the experiment's order.
"""
