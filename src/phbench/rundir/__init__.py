"""What a training run writes and reads in its folder: the layout, atomic writes, the eval log
and summary, checkpoint counters (`records`), the provenance and config checks (`manifest`),
whole folders read back (`reading`), the lock that keeps one process per folder (`lock`), and the
compact scores a complete run exports (`scores`; made by `export`, with the numbers of
`score_stats`). Training writes through it and reporting reads through it; it imports neither."""
