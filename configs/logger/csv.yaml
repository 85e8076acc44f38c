# Lightning's CSV logger writing into the run dir (no network); becomes train.csv.
kind: csv
log_every_n_steps: 1              # updates between logged rows
