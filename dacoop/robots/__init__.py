"""The bridge to real robots: seeing them (cameras, AprilTags, tracking) and commanding them.

The serial side:

- `dacoop.robots.protocol`: the versioned binary frames (pure Python, no pyserial).
- `dacoop.robots.link`: `RobotLink` and `LinkGroup`, the host end of serial ports and radio
  bridges (pyserial).
- `dacoop.robots.fake_robot`: `FakeRobot` and `FakeRobotServer`, the reference robot side,
  runnable on a pseudo-terminal so the whole loop can be tested without hardware.

The byte layout and the rules firmware must follow are in docs/protocol.md. Nothing is
imported here, so importing one submodule pulls in only what that submodule needs.
"""
