"""Reporting: from compact scores to tables and figures. `selection` picks the scores of one
experiment, `tables` holds one spec per table, `render` writes them as CSV, LaTeX and Markdown,
`figures` draws the figures, `artefacts` runs the whole flow for one experiment folder; `paired`
and `paired_report` are the paired stage-2 experiment's analysis. Reads run folders and scores
through `phbench.rundir`; never imports an agent or the training code."""
