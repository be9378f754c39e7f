"""kite-build-dataset: build the Parquet dataset from recorded episodes (+ labels), or import
the original KITE code's grounding folders.

Usage::

    # episodes/*.mcap (+ *.mcap.part) -> dataset/ (grounding/, skills/<skill>/, manifest.json)
    kite-build-dataset episodes/ --out dataset/

    # with the annotator's labels and the plain images they refer to, 4 worker processes
    kite-build-dataset episodes/ --out dataset/ --labels labels.sqlite --images images/ --workers 4

    # small clouds for a quick experiment; keep failed demos (success=false) in the skill rows
    kite-build-dataset episodes/ --out dataset_small/ --points 2048 --include-failed

    # other episode-level split fractions (train, val, test)
    kite-build-dataset episodes/ --out dataset/ --split-fractions 0.7,0.15,0.15

    # import KITE's grounding data: data/train/{images,keypoints,lang} (+ data/train_test/)
    kite-build-dataset import-kite data/train --out dataset_kite/ --out-of-image clip

Prints counts per skill and split, keypoint projection figures, every skipped file with its
reason, and the output path. Exit code 0 when a dataset was written (even if some episodes
were skipped), 1 when nothing could be built, 2 on bad arguments or inputs.
(An episodes directory literally named ``import-kite`` must be given as ``./import-kite``.)
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from kite_data import schema
from kite_data.dataset_builder import BuildReport, build_dataset
from kite_data.kite_import import OUT_OF_IMAGE_POLICIES, ImportReport, import_kite


def format_build_report(r: BuildReport) -> str:
    lines = [f"episodes: {r.n_episodes_built} built of {r.n_episodes_found} found, {len(r.skipped)} skipped, "
             f"{len(r.excluded_failed)} failed demos excluded"]
    if r.written:
        g = r.grounding_counts
        lines.append(f"grounding rows: {g['total']}  (" + ", ".join(f"{k} {v}" for k, v in g["by_split"].items())
                     + ")  by source: " + ", ".join(f"{k} {v}" for k, v in g["by_source"].items()))
        lines.append("skill rows:          " + "  ".join(f"{s:>6}" for s in schema.SPLITS))
        for skill, per in r.skill_counts.items():
            lines.append(f"  {skill:<18} " + "  ".join(f"{per.get(s, 0):>6}" for s in schema.SPLITS))
    p = r.projection
    lines.append(f"keypoints projected: {p.n_projected}, in frame {p.fraction_in_frame:.1%}, visible "
                 f"{p.fraction_visible:.1%}, dropped out of frame {p.n_dropped_out_of_frame}, corrected "
                 f"{p.n_corrected}; median masked points per skill row {r.mask_points_median:.0f}")
    for s in r.skipped:
        lines.append(f"skipped {s.file}: {s.reason}")
    for eid in r.excluded_failed:
        lines.append(f"excluded failed demo {eid}")
    for issue in r.step_issues:
        lines.append(f"note {issue}")
    for s in r.label_skips:
        lines.append(f"label {s.label_id} ({s.where}) not used: {s.reason}")
    lines.append(f"wrote {r.out_dir}" if r.written else f"nothing built; {r.out_dir} left unchanged")
    return "\n".join(lines)


def format_import_report(r: ImportReport) -> str:
    lines = [f"imported {r.n_rows} grounding rows from {r.n_images} images ("
             + ", ".join(f"{k} {v}" for k, v in r.counts.items()) + ")"]
    if r.n_extra_keypoints:
        lines.append(f"{r.n_extra_keypoints} extra keypoints beyond the first were not imported (--all-keypoints)")
    if r.out_of_image_count:
        lines.append(f"{r.out_of_image_count} keypoints outside their image ({r.out_of_image_policy}ped) in: "
                     + ", ".join(r.out_of_image_files))
    for s in r.skipped:
        lines.append(f"skipped {s.file}: {s.reason}")
    lines.append(f"wrote {r.out_dir}")
    return "\n".join(lines)


def _build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="kite-build-dataset", description=__doc__.split("\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="import mode: kite-build-dataset import-kite DIR --out DATASET_DIR "
                                        "(see kite-build-dataset import-kite --help)")
    ap.add_argument("episodes_dir", help="directory with *.mcap / *.mcap.part episodes")
    ap.add_argument("--out", required=True, help="dataset directory to (re)write")
    ap.add_argument("--labels", help="label store (SQLite) written by kite-annotate")
    ap.add_argument("--images", help="directory the label store's plain images are relative to")
    ap.add_argument("--points", type=int, default=20000, help="points per fused cloud (default 20000)")
    ap.add_argument("--workers", type=int, default=2, help="worker processes (default 2; 1 = in-process)")
    ap.add_argument("--include-failed", action="store_true", help="keep failed demos (success=false)")
    ap.add_argument("--split-fractions", default="0.8,0.1,0.1", metavar="TRAIN,VAL,TEST",
                    help="episode-level split fractions (default 0.8,0.1,0.1; by a hash of the episode id)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("-v", "--verbose", action="store_true", help="log INFO messages")
    return ap


def _fractions(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError as e:
        raise ValueError(f"--split-fractions {text!r}: expected three numbers like 0.8,0.1,0.1") from e


def _import_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="kite-build-dataset import-kite",
                                 description="import KITE grounding folders (DIR and DIR_test) into a dataset")
    ap.add_argument("src_dir", help="folder with images/, keypoints/, lang/ (test split: sibling DIR_test/)")
    ap.add_argument("--out", required=True, help="dataset directory to (re)write")
    ap.add_argument("--out-of-image", choices=OUT_OF_IMAGE_POLICIES, default="drop",
                    help="what to do with keypoints outside their image (default drop)")
    ap.add_argument("--all-keypoints", action="store_true", help="one row per keypoint (default: first only)")
    ap.add_argument("--val-fraction", type=float, default=0.1, help="share of DIR carved out as val (default 0.1)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("-v", "--verbose", action="store_true", help="log INFO messages")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    importing = bool(argv) and argv[0] == "import-kite"
    args = (_import_parser() if importing else _build_parser()).parse_args(argv[1:] if importing else argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        if importing:
            rep = import_kite(args.src_dir, args.out, out_of_image=args.out_of_image,
                              all_keypoints=args.all_keypoints, val_fraction=args.val_fraction,
                              progress=not args.no_progress)
            print(format_import_report(rep))
            return 0 if rep.n_rows else 1
        report = build_dataset(args.episodes_dir, args.out, labels=args.labels, images_dir=args.images,
                               n_points=args.points, workers=args.workers, include_failed=args.include_failed,
                               split_fractions=_fractions(args.split_fractions), progress=not args.no_progress)
    except (FileNotFoundError, ValueError) as e:
        print(f"kite-build-dataset: error: {e}", file=sys.stderr)
        return 2
    print(format_build_report(report))
    return 0 if report.written else 1


if __name__ == "__main__":
    sys.exit(main())
