"""Recordings in the ecosystem's formats, beside the CSV: the MAVLink traffic as a ``.tlog`` (``tlog.py``) and the
recording as MCAP with JSON schemas for Foxglove (``mcap_writer.py``). Writers run off the control loop's thread."""
