"""The scan summary's account of frame flags."""

from hoicap.pipeline.summary import flag_breakdown


def test_flag_breakdown_counts_frames_per_stage_and_mask_kinds():
    flags = {
        "000001": ["masks: left_hand: iou 0.12 with previous", "masks: object_1: iou 0.20 with previous"],
        "000002": ["masks: right_hand: empty", "masks: object_1: area jump x2.40", "no points: no depth"],
        "000003": ["not posed by sfm", "no points: not posed"],
        "000004": ["condition: clip_000 frame 3 has no hand or object point"],
    }
    assert flag_breakdown(flags) == ("masks 2 (per label and frame: 2 low IoU with the previous frame, 1 area jumps, "
                                     "1 lost); points 2; poses 1; condition 1")
