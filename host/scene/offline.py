"""A meshcat "window" with no server: it keeps the scene tree itself and writes static HTML.

It accepts the same commands as meshcat's ``ViewerWindow`` (so a
``meshcat.Visualizer(window=OfflineWindow())`` works unchanged) and stores
them in a scene tree exactly as meshcat's ZMQ server does; :meth:`get_scene`
then renders the self-contained page the server's ``get_scene`` would: the
viewer's JavaScript inlined, every command embedded, animations included. No
socket, no process: a replay file is written offline.
"""

from __future__ import annotations

import base64
import warnings
from pathlib import Path
from typing import Any

import umsgpack

with warnings.catch_warnings():  # meshcat's package import loads its server, which warns about pyzmq
    warnings.filterwarnings("ignore", category=DeprecationWarning, message=".*ioloop.*")
    from meshcat.servers.tree import SceneTree, find_node, walk


def import_meshcat() -> Any:
    """``meshcat`` with its visualizer loaded, without pyzmq's deprecation warning about its ioloop."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, message=".*ioloop.*")
        import meshcat
        import meshcat.visualizer  # loads meshcat.servers.zmqserver under the filter
    return meshcat


def _viewer_js_path() -> Path:
    import meshcat

    return Path(meshcat.__file__).resolve().parent / "viewer" / "dist" / "main.min.js"


def _command_js(data: bytes) -> str:
    b64 = base64.b64encode(data).decode("ascii")
    return (
        f'fetch("data:application/octet-binary;base64,{b64}")'
        ".then(res => res.arrayBuffer())"
        ".then(buffer => viewer.handle_command_bytearray(new Uint8Array(buffer)));\n"
    )


_PAGE = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{title}</title></head>
<body>
<div id="meshcat-pane"></div>
<script>
{js}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
{commands}
</script>
<style>
body {{ margin: 0; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
</style>
</body>
</html>
"""


class OfflineWindow:
    """Stores meshcat commands in a scene tree; renders them as one HTML page."""

    def __init__(self, title: str = "hapticbox scene") -> None:
        self.title = title
        self.tree: Any = SceneTree()
        self.web_url = ""

    def send(self, command: Any) -> None:
        data = command.lower()
        cmd = data["type"]
        path = [p for p in data["path"].split("/") if p]
        packed = umsgpack.packb(data)
        if cmd == "set_transform":
            find_node(self.tree, path).transform = packed
        elif cmd == "set_object":
            node = find_node(self.tree, path)
            node.object = packed
            node.properties = []
        elif cmd == "set_property":
            find_node(self.tree, path).properties.append(packed)
        elif cmd == "set_animation":
            find_node(self.tree, path).animation = packed
        elif cmd == "delete":
            if path:
                parent = find_node(self.tree, path[:-1])
                if path[-1] in parent:
                    del parent[path[-1]]
            else:
                self.tree = SceneTree()
        else:
            raise ValueError(f"offline window: unsupported meshcat command {cmd!r}")

    def get_scene(self) -> str:
        commands = []
        for node in walk(self.tree):
            if node.object is not None:
                commands.append(_command_js(node.object))
            for p in node.properties:
                commands.append(_command_js(p))
            if node.transform is not None:
                commands.append(_command_js(node.transform))
            if node.animation is not None:
                commands.append(_command_js(node.animation))
        js = _viewer_js_path().read_text(encoding="utf-8")
        title = self.title.replace("<", "&lt;").replace(">", "&gt;")
        return _PAGE.format(title=title, js=js, commands="".join(commands))

    def close(self) -> None:
        pass
