"""The UWHandles dataset toolkit: reading exports, statistics, merge/split and perspective crops."""

from uwhandles.dataset.coco import Category, CocoDataset, dataset_from_dict, dataset_to_dict, load_coco
from uwhandles.dataset.merge import merge_coco, sequences_of, split_by_sequence
from uwhandles.dataset.stats import annotation_table, dataset_stats, stats_markdown


def load_many(paths: list, *, require_poses: bool = True) -> CocoDataset:
    """One dataset from one or several COCO files (several are merged: new ids, shared categories)."""
    sets = [load_coco(p, require_poses=require_poses) for p in paths]
    if len(sets) == 1:
        return sets[0]
    return dataset_from_dict(merge_coco(sets), "+".join(str(p) for p in paths), require_poses=require_poses)


__all__ = [
    "Category",
    "CocoDataset",
    "annotation_table",
    "dataset_from_dict",
    "dataset_to_dict",
    "dataset_stats",
    "load_coco",
    "load_many",
    "merge_coco",
    "sequences_of",
    "split_by_sequence",
    "stats_markdown",
]
