"""An HTML template for ``dvc plots show`` / ``dvc plots diff`` that draws its charts offline.

DVC's default page loads vega, vega-lite and vega-embed from a CDN, so without a network
its charts stay blank. This template inlines the same three libraries from the
``vl-convert-python`` package (``vl_convert.javascript_bundle``) and leaves out DVC's
``{scripts}`` placeholder, through which the CDN tags would come back. DVC fills
``{plot_divs}`` (and ``{refresh_tag}``) with its charts; see ``dvc_render/html.py``.
"""

from __future__ import annotations

from pathlib import Path

import vl_convert

from zstl.core.atomic import write_bytes as atomic_write_bytes

PAGE = """<!DOCTYPE html>
<html>
<head>
    {refresh_tag}
    <meta charset="utf-8">
    <title>DVC Plot</title>
    <script type="text/javascript">
(() => {
BUNDLE
})();
    </script>
    <style>
        table {
            border-spacing: 15px;
        }
        img {
            max-width: 100%;
            height: auto;
        }
    </style>
</head>
<body>
    {plot_divs}
</body>
</html>
"""


def vega_lite_version() -> str:
    """The newest Vega-Lite 5 that vl-convert bundles: DVC's plot templates are Vega-Lite 5 specs."""
    fives = [v for v in vl_convert.get_vegalite_versions() if v.split(".")[0] == "5"]
    return max(fives, key=lambda v: tuple(int(part) for part in v.split(".")))


def offline_template() -> str:
    """The page, with vega, vega-lite and vega-embed inlined (about 0.9 MB)."""
    # PAGE wraps the bundle in a function, so its top-level names stay clear of DVC's per-chart
    # scripts; it sets window.vegaEmbed, which those scripts call. An inline script would end
    # at the first "</script", hence the escape.
    bundle = vl_convert.javascript_bundle(vl_version=vega_lite_version())
    return PAGE.replace("BUNDLE", bundle.replace("</script", "<\\/script"))


def write_template(path: Path) -> None:
    """Write the template to ``path`` (atomically)."""
    atomic_write_bytes(Path(path), offline_template().encode())
