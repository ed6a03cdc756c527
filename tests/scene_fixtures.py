"""A hand-made scene in the ``zstl predict --scene`` format, shared by the predict and API tests."""

SCENE = {
    "walls": [[0.0, -3.0, 4.0, 0.5, 0.0]],
    "boxes": [[1.5, 0.0, 0.3, 0.3, 0.0]],
    "circles": [[-1.0, 2.0, 0.4]],
    "start": [0.0, 0.0, 0.0],
    "approach": [[-0.5, 0.0, 0.0], [-0.25, 0.0, 0.0]],
}
