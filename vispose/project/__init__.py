"""Annotation projects (``*.vispose.json``): the data model the annotator edits and export reads.

See ``docs/format.md`` for the file schema. No GUI or GL code here.
"""

from vispose.project.builder import blurry_frames, load_objects_yaml, new_project
from vispose.project.inputs import OpenedInputs, open_inputs
from vispose.project.model import (
    REASONS,
    AnnotationProject,
    Category,
    ExcludeReason,
    InputRef,
    ObjectInstance,
    ProjectInputs,
    Provenance,
)
from vispose.project.quality import FrameQuality, bad_frames, load_quality_csv
from vispose.project.schema import PROJECT_SUFFIX, SCHEMA_VERSION
from vispose.project.store import (
    InputProblem,
    backup_path,
    check_inputs,
    load_project,
    make_ref,
    rehash_inputs,
    save_project,
    sha256_file,
    sha256_image_folder,
)

__all__ = [
    "PROJECT_SUFFIX",
    "REASONS",
    "SCHEMA_VERSION",
    "AnnotationProject",
    "Category",
    "ExcludeReason",
    "FrameQuality",
    "InputProblem",
    "InputRef",
    "ObjectInstance",
    "OpenedInputs",
    "ProjectInputs",
    "Provenance",
    "backup_path",
    "bad_frames",
    "blurry_frames",
    "check_inputs",
    "load_objects_yaml",
    "load_project",
    "load_quality_csv",
    "make_ref",
    "new_project",
    "open_inputs",
    "rehash_inputs",
    "save_project",
    "sha256_file",
    "sha256_image_folder",
]
