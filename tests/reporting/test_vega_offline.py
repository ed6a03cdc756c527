"""The offline page for ``dvc plots show``: libraries inlined, DVC's placeholders kept, and named where DVC looks."""

from __future__ import annotations

import configparser
import os
import shlex
from pathlib import Path

import pytest
import yaml
from dvc_render import VegaRenderer, render_html

from zstl.reporting import vega_offline

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("vega") / "template.html"
    vega_offline.write_template(path)
    return path


def test_template_inlines_the_libraries_and_keeps_only_dvcs_placeholders(template: Path) -> None:
    page = template.read_text()
    assert page.count("{plot_divs}") == 1 and "{refresh_tag}" in page
    assert "{scripts}" not in page  # DVC would put its CDN <script src> tags there
    assert "<script src" not in page and "window.vegaEmbed=" in page
    assert vega_offline.vega_lite_version().startswith("5.")


def test_dvc_renders_into_the_template_without_loading_anything(template: Path, tmp_path: Path) -> None:
    renderer = VegaRenderer([{"epoch": 1, "loss": 2.0, "rev": "workspace"}], "loss", x="epoch", y="loss")
    index = render_html([renderer], tmp_path / "index.html", html_template=template)
    page = Path(index).read_text()
    assert "vegaEmbed('#loss', spec)" in page and "cdn.jsdelivr" not in page and "{plot_divs}" not in page


def _plot_argument(flag: str) -> str:
    """The value of ``flag`` in the plot stage's command in dvc.yaml."""
    cmd = shlex.split(yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]["plot"]["cmd"])
    return cmd[cmd.index(flag) + 1]


def test_dvc_config_names_the_template_that_the_plot_stage_writes() -> None:
    # DVC reads the page only from `dvc plots show --html-template` or this config key, never from dvc.yaml
    config = configparser.ConfigParser()
    config.read(REPO / ".dvc" / "config")
    # DVC resolves a relative html_template from the .dvc/ directory
    path = os.path.normpath(Path(".dvc") / config["plots"]["html_template"])
    assert path == os.path.normpath(_plot_argument("--template"))
    outs = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]["plot"]["outs"]
    assert path in outs
