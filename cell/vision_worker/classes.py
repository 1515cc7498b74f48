"""The battery classes of the paper, in label order (YOLO and COCO ids 0..3); the job record's list."""

from cell.io.links.jobs import BATTERY_CLASSES

CLASSES = BATTERY_CLASSES
