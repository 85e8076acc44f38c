"""Reporting: selection of compact scores (`selection`), aggregation into table data
(`aggregate`), LaTeX/CSV tables (`tables`), figures (`figures`), the paired experiment's
analysis (`paired`, `paired_report`). Reads run folders and scores through `phbench.rundir`;
never imports an agent or the training code."""
