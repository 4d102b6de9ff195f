"""The rig in a browser (viser): the 3D rig from its MJCF model moving with the measured joints,
the target as a ghost, read-outs, controls that steer a live controller, the payload camera's
view, and recordings played back with a time slider. The package's public names; the work is in
its modules (scene, draw, panels, page, playback, controls, live). viser and MuJoCo load only when
a page is made, so `import controller` stays light."""
from controller.web.page import DEFAULT_HOST, DEFAULT_PORT, RigPage, WebError, parse_address
from controller.web.panels import Sample, StatusPanel, margin_colour
from controller.web.playback import Playback, sample_from_row
from controller.web.scene import RigModel, SceneError

__all__ = ["RigPage", "WebError", "parse_address", "DEFAULT_HOST", "DEFAULT_PORT", "Sample", "StatusPanel",
           "margin_colour", "Playback", "sample_from_row", "RigModel", "SceneError"]
