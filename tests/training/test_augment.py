import cv2
import numpy as np

from ascsw.training.augment import augment


def band_image(width: int = 24):
    """A grey 256x256 image with one dark vertical band, and its mask."""
    rgb = np.full((256, 256, 3), 200, np.uint8)
    mask = np.zeros((256, 256), bool)
    rgb[:, 116:116 + width] = 20
    mask[:, 116:116 + width] = True
    return rgb, mask


def test_zoom_out_shows_thinner_cables_with_masks_on_them():
    rgb, mask = band_image()
    half_width = {1.0: [], 3.0: []}
    for seed in range(40):
        for zoom, widths in half_width.items():
            img, m = augment(np.random.default_rng(seed), rgb, mask, (224, 224), zoom_out=zoom)
            assert m.shape == (224, 224) and img.shape == (224, 224, 3)
            if m.any() and not m.all():
                # the mask lies on the band: dark where labelled, light elsewhere
                assert img[m].mean() < img[~m].mean() - 0.3
                # the band's half-width is the largest distance from a labelled pixel to the nearest unlabelled one
                widths.append(cv2.distanceTransform(m.astype(np.uint8), cv2.DIST_L2, 3).max())
    assert len(half_width[3.0]) > 30
    assert np.median(half_width[3.0]) < 0.8 * np.median(half_width[1.0])
