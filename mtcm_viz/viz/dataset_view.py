"""Ground truth of a split in a Rerun recording: image, candidates, sources, instruction."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from mtcm_viz.data.schema import Dataset, Sample
from mtcm_viz.viz.stream import Sink, open_stream

GT_CLASSES = [(0, "candidate", (150, 150, 150)), (1, "target", (40, 220, 60))]
SOURCE_CLASSES = [(0, "source", (80, 120, 230)), (1, "target source", (80, 200, 255))]


def view_dataset(ds: Dataset, out: Path, *, progress: Callable[[int], None] | None = None) -> Path:
    """Log a split's ground truth on a ``sample`` timeline; returns the written path."""
    import rerun as rr
    import rerun.blueprint as rrb

    blueprint = rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(name="scene", origin="scene"),
            rrb.TextDocumentView(name="instruction", origin="instruction"),
            column_shares=[3, 1],
        ),
        collapse_panels=True,
    )
    with open_stream(
        Sink(save=out),
        application_id="mtcm-viz-dataset",
        recording_id=f"dataset-{ds.content_hash}",
        blueprint=blueprint,
    ) as rec:
        rec.log("scene/candidates", rr.AnnotationContext(GT_CLASSES), static=True)
        rec.log("scene/sources", rr.AnnotationContext(SOURCE_CLASSES), static=True)
        rec.send_property(
            "dataset", rr.AnyValues(root=str(ds.root), split=ds.split, lang=ds.lang, content_hash=ds.content_hash)
        )
        last_scene = None
        for i, s in enumerate(ds.samples):
            rec.set_time("sample", sequence=i)
            if s.scene.scene_id != last_scene:
                rec.log("scene/image", rr.EncodedImage(path=s.scene.image_path))
                last_scene = s.scene.scene_id
            _log_sample(rr, rec, s)
            if progress:
                progress(1)
    return out


def _log_sample(rr, rec, s: Sample) -> None:
    sc = s.scene
    rec.log(
        "scene/candidates",
        rr.Boxes2D(
            array=[b.as_xywh() for b in sc.candidates],
            array_format=rr.Box2DFormat.XYWH,
            class_ids=[1 if k == s.target else 0 for k in range(sc.n_candidates)],
            radii=[2.0 if k == s.target else 1.0 for k in range(sc.n_candidates)],
        ),
    )
    rec.log(
        "scene/sources",
        rr.Boxes2D(
            array=[src.box.as_xywh() for src in sc.sources],
            array_format=rr.Box2DFormat.XYWH,
            class_ids=[1 if k == s.target_source else 0 for k in range(len(sc.sources))],
            labels=[src.name for src in sc.sources],
        ),
    )
    target = "absent from the scene" if s.target is None else f"candidate {s.target}"
    tags = ", ".join(s.tags) or "none"
    rec.log(
        "instruction",
        rr.TextDocument(
            f"**{md_escape(s.instruction)}**\n\n- scene: `{sc.scene_id}`\n- target: {target}\n"
            f"- source: {sc.sources[s.target_source].name if s.target_source is not None else '-'}\n"
            f"- destination: {s.destination or '-'}\n- tags: {tags}\n",
            media_type=rr.MediaType.MARKDOWN,
        ),
    )


def md_escape(text: str) -> str:
    """Escape markdown control characters in user text."""
    for ch in "\\`*_[]<>#|":
        text = text.replace(ch, "\\" + ch)
    return text


def view_split(
    data: Path,
    out: Path,
    *,
    split: str = "validation",
    lang: str = "en",
    skip_invalid: bool = False,
    progress: Callable[[str, int], Callable[[int], None]] | None = None,
) -> Dataset:
    """Load a split and write its ground-truth recording to ``out``; returns the split (for its skipped lines)."""
    from mtcm_viz.data import load_split

    ds = load_split(data, split, lang=lang, skip_invalid=skip_invalid)
    view_dataset(ds, out, progress=progress("logging", len(ds.samples)) if progress else None)
    return ds
