"""Inspecting labelled datasets in Rerun (`annotate view`).

The flow is dataset -> episodes -> one Rerun recording -> a sink: an .rrd file, a native viewer
spawned on this machine, or the web viewer served on 127.0.0.1. The recording is the same for
every sink, so what a test reads back from an .rrd is exactly what a researcher sees.

Modules, one job each:
    dataset.py    open a LeRobot v3.0 dataset written by annotate and read single episodes
    selection.py  turn `--episode 12 --episode 10-20` into episode indices
    columns.py    decide what a dataset can show (images, boxes, gripper pixel, EE, gripper)
    record.py     log one episode into a RecordingStream, column by column
    blueprint.py  the layout: one tab per episode, no panel arranging by hand
    offline.py    the rerun executable and an environment with its analytics switched off
    native.py     spawn the native viewer and stream the recording into it
    web.py        serve the web viewer on 127.0.0.1 behind a policy that keeps it offline
    session.py    one view request: dataset + episodes + layout, written to any sink
    readback.py   read an .rrd back into per-entity rows (tests, and the --save summary)
"""
