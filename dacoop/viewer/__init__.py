"""The browser viewer: live episodes with their forces and decisions, controls, teleop, arena
editing (by file and in the browser), recordings and replays, and a live view for training and
evaluation loops.

Modules: settings (what `dacoop view` starts with, and the controllers it names), scene
(drawing one Snapshot), panel (the panel: the episode's text, the viewer's controls and
notices), live (the render thread, LiveView), curve (a training run's learning curve in the
panel), editor (the arena edits, as pure functions), commands (what each of the viewer's
commands does; which arena files a browser may open and save), app (the interactive viewer:
the simulation thread that puts the parts together), teleop, watch (the arena file watcher),
recording (episode files, offline HTML pages, the writer thread), playback (`dacoop replay`),
cli (the `view` and `replay` subcommands, `--view`). Only live, recording, playback and app
import viser when loaded.
"""
