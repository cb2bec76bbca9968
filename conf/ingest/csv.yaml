# CSV: one recording per file, columns named in ingest.csv.columns (the pipeline's conventions by default).
defaults:
  - common
  - _self_
source: csv
