"""The browser viewer: live episodes with their forces and decisions, controls, teleop, arena
editing, recordings and replays, and a live view for training and evaluation loops.

Modules: settings (what `dacoop view` starts with; no viser), scene (drawing one Snapshot),
panel (the episode panel's text), live (the render thread, LiveView), app (the interactive
viewer: simulation thread, command queue, GUI), teleop, watch (the arena file watcher),
recording (episode files and offline HTML pages), playback (`dacoop replay`), cli (the `view`
and `replay` subcommands, `--view`). Everything but settings and cli imports viser when loaded.
"""
