"""recorder: capture live devices into MCAP, time-synchronized, losing nothing.

- :mod:`recorder.config`     the trial config (TOML): devices, transports, mounting, latency
- :mod:`recorder.transports` serial (pyserial URLs), UDP (multicast, IEC 61162-450), TCP, capture files; PPS lines
- :mod:`recorder.protocols`  one file per device protocol (decoder + encoder), one registry
- :mod:`recorder.clock`      monotonic -> GNSS-disciplined UTC (ZDA/RMC, PPS)
- :mod:`recorder.processor`  one read in: raw record, parsed messages, diagnostics
- :mod:`recorder.output`     files: crash-safe flushing, rotation, full disk
- :mod:`recorder.session`    the live recording: reader threads, writer loop
- :mod:`recorder.recover`    a cut-short file to a valid indexed MCAP
- :mod:`recorder.reparse`    re-parse a recording from its raw channels
- :mod:`recorder.status`     the live status line
- :mod:`recorder.errors`     the room's exceptions (``RecorderError``)

See docs/recorder.md; ``recorder/example_trial.toml`` is a complete config.
"""
