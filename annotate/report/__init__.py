"""`annotate report`: one self-contained HTML page that says whether a dataset's labels are right.

The flow is dataset -> label table (every frame, no images) -> dataset figures, flags and, when
there is ground truth, scores -> per-episode sections for the episodes worth looking at -> one
HTML file with every plot embedded as a data: URI, so it opens from disk, can be mailed, and
requests nothing from anywhere.

Modules, one job each:
    columns.py   the one place that reads boxes and object positions, in every form they are stored
    labels.py    the label table of the whole dataset and its per-episode slices
    tokens.py    thought length in tokens (a local HF tokenizer, or a stated approximation)
    flags.py     checks that point at episodes which look wrong
    truth.py     scores against ground truth the generators write beside their demos
    figures.py   matplotlib figures (Agg) and camera strips (PIL), as data: URIs
    page.py      the HTML page
    build.py     one report request, written atomically
"""
