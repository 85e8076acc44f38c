# Lightning's CSV logger writing into the run dir (no network); becomes train.csv.
kind: csv
