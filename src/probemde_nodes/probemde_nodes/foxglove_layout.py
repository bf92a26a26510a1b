"""The shipped Foxglove layout of a live session (config/foxglove/probemde.json), built with foxglove-sdk's layout
types: RGB with the probe paths, depth, variance; the arms, contacts and paths in 3D; U_total over time; the
nodes' /diagnostics. `python -m probemde_nodes.foxglove_layout` rewrites the file (``--check`` compares)."""
from __future__ import annotations

import argparse
import json

from probemde_core.config import config_dir
from probemde_core.wire.contract import TOPICS

LAYOUT_FILE = "foxglove/probemde.json"
#: U_total of the server's latest prediction: a JSON channel of the live view that a Plot panel can draw
U_TOTAL_TOPIC = "/probemde/u_total"


def layout() -> dict:
    """The layout as the JSON object Foxglove imports."""
    import foxglove.layouts as fl

    def image(topic: str, colormap: bool) -> fl.ImagePanel:
        mode = fl.ImageModeConfig(image_topic=topic, **({"color_mode": "colormap"} if colormap else {}))
        return fl.ImagePanel(config=fl.ImageConfig(image_mode=mode))

    three_d = fl.ThreeDeePanel(config=fl.ThreeDeeConfig(
        follow_tf="camera_optical",
        layers={"probemde-arms": fl.BaseRendererUrdfLayerSettings(layer_id="foxglove.Urdf", source_type="topic",
                                                                  topic=TOPICS["robot_description"],
                                                                  label="Virtuoso arms", visible=True)},
        topics={TOPICS["measurements"]: fl.BaseRendererPointCloudTopicSettings(visible=True),
                TOPICS["markers"]: fl.BaseRendererRosMarkerTopicSettings(visible=True)}))
    plot = fl.PlotPanel(config=fl.PlotConfig(paths=[fl.PlotSeries(value=f"{U_TOTAL_TOPIC}.u_total_m2",
                                                                  label="U_total [m^2]")]))
    row = lambda *panels: fl.SplitContainer(direction="row",  # noqa: E731
                                            items=[fl.SplitItem(content=p) for p in panels])
    content = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=row(image(TOPICS["image"], False), image(TOPICS["depth"], True),
                                 image(TOPICS["variance"], True))),
        fl.SplitItem(proportion=1.5, content=row(three_d, plot, fl.DiagnosticsSummaryPanel())),
    ])
    return json.loads(fl.Layout(content=content).to_json())


def layout_text() -> str:
    return json.dumps(layout(), indent=2, sort_keys=True) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=f"Write config/{LAYOUT_FILE}, the Foxglove layout of a live session.")
    parser.add_argument("--check", action="store_true", help="only check the committed layout is up to date")
    args = parser.parse_args(argv)
    path = config_dir() / LAYOUT_FILE
    if args.check:
        fresh = path.is_file() and path.read_text() == layout_text()
        print(f"{path} is {'up to date' if fresh else 'out of date: run python -m probemde_nodes.foxglove_layout'}")
        return 0 if fresh else 1
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(layout_text())
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
