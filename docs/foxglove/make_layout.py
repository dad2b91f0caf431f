"""Writes docs/foxglove/akfs-log.json, the Foxglove layout for annotated MCAPs, with the layout API
of foxglove-sdk (``pip install foxglove-sdk``; not a dependency of akfs-log):

    python docs/foxglove/make_layout.py

Panels: the colour image, the valid mask, a 3D view (the depth as a coloured cloud, the keyframe
poses, the TF tree, in the ``world`` frame) and the error against the threshold. The topics are
those of a TUM or ``convert`` input (``/camera/rgb``, ``/camera/depth``, ``/camera/calibration``);
for a ROS input, pick your camera's topics in the image and 3D panels' settings.
"""

from pathlib import Path

import foxglove.layouts as fl

RGB, DEPTH, CALIBRATION = "/camera/rgb", "/camera/depth", "/camera/calibration"
KEYFRAME = "/akfs/keyframe.is_keyframe"  # 1 on keyframes: off by default, a click shows it


def image(title: str, topic: str) -> fl.ImagePanel:
    return fl.ImagePanel(title=title, config=fl.ImageConfig(image_mode=fl.ImageModeConfig(
        image_topic=topic, calibration_topic=CALIBRATION)))  # fmt: skip


def layout() -> fl.Layout:
    three_d = fl.ThreeDeePanel(
        title="3D: depth cloud and keyframe poses",
        config=fl.ThreeDeeConfig(
            fixed_frame="world",
            follow_mode="follow-none",
            topics={
                DEPTH: fl.BaseRendererImageTopicSettings(
                    visible=True,
                    render_mode="pointCloud",
                    sibling_rgb_topic=RGB,
                    camera_info_topic=CALIBRATION,
                    color_mode="rgb",
                    point_size=2,
                    cube_outline=False,
                    point_shape="circle",
                ),
                "/akfs/keyframe_pose": fl.BaseRendererPoseTopicSettings(
                    visible=True, type="axis", axis_scale=0.3
                ),
            },
        ),
    )
    plot = fl.PlotPanel(
        title="error vs threshold",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value="/akfs/error.error", label="error e_t", color="#4e79a7"),
                fl.PlotSeries(
                    value="/akfs/threshold.threshold", label="threshold", color="#e15759"
                ),
                fl.PlotSeries(
                    value="/akfs/keyframe.is_keyframe",  # 1 on keyframes; a click shows it
                    label="keyframe (1)",
                    color="#59a14f",
                    line_interpolation="step",
                    enabled=False,
                ),
            ],
            show_legend=True,
            x_axis_val="timestamp",
        ),
    )
    images = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(proportion=1, content=image("colour", RGB)),
            fl.SplitItem(proportion=1, content=image("valid mask M", "/akfs/mask")),
        ],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="column",
            items=[
                fl.SplitItem(
                    proportion=2,
                    content=fl.SplitContainer(
                        direction="row",
                        items=[
                            fl.SplitItem(proportion=2, content=three_d),
                            fl.SplitItem(proportion=1, content=images),
                        ],
                    ),
                ),
                fl.SplitItem(proportion=1, content=plot),
            ],
        )
    )


if __name__ == "__main__":
    out = Path(__file__).with_name("akfs-log.json")
    out.write_text(layout().to_json() + "\n")
    print(f"wrote {out}")
