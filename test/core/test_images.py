"""Image decoding as camera drivers publish (projective_servo.images): raw encodings and compressed."""
import array

import cv2
import numpy as np
import pytest

from projective_servo.errors import InputError
from projective_servo.images import decode_compressed, decode_raw, to_gray


@pytest.fixture
def rgb():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    img[5:20, 10:30] = (250, 20, 30)         # a flat patch survives JPEG nearly exactly
    return img


def _raw(img, channels, pad=0):
    h, w = img.shape[:2]
    row = img.reshape(h, -1)
    padded = np.zeros((h, row.shape[1] + pad), np.uint8)
    padded[:, :row.shape[1]] = row
    return dict(height=h, width=w, step=padded.shape[1], data=padded.tobytes())


@pytest.mark.parametrize('encoding, convert', [('rgb8', None), ('bgr8', cv2.COLOR_RGB2BGR),
                                               ('rgba8', cv2.COLOR_RGB2RGBA), ('bgra8', cv2.COLOR_RGB2BGRA)])
def test_colour_encodings_give_the_same_rgb(rgb, encoding, convert):
    wire = rgb if convert is None else cv2.cvtColor(rgb, convert)
    out = decode_raw(encoding, **_raw(wire, wire.shape[2], pad=3))
    assert out.shape == rgb.shape and out.dtype == np.uint8
    np.testing.assert_array_equal(out, rgb)


def test_mono8_becomes_three_equal_channels(rgb):
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    out = decode_raw('mono8', **_raw(gray, 1, pad=1))
    assert out.shape == rgb.shape
    for c in range(3):
        np.testing.assert_array_equal(out[:, :, c], gray)
    np.testing.assert_array_equal(to_gray(out), gray)


@pytest.mark.parametrize('bigendian', [False, True])
def test_mono16_is_scaled_by_its_bit_depth(rgb, bigendian):
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    twelve_bit = gray.astype(np.uint16) * 16 + 7           # a 12-bit camera, low-aligned
    wire = twelve_bit.astype('>u2' if bigendian else '<u2')
    out = decode_raw('mono16', height=gray.shape[0], width=gray.shape[1], step=gray.shape[1] * 2,
                     data=wire.tobytes(), is_bigendian=bigendian)
    np.testing.assert_array_equal(out[:, :, 0], gray)


def test_raw_accepts_the_buffer_types_of_rclpy_and_rosbags(rgb):
    fields = _raw(rgb, 3)
    for data in (array.array('B', fields['data']), np.frombuffer(fields['data'], np.uint8), list(fields['data'])):
        np.testing.assert_array_equal(decode_raw('rgb8', **{**fields, 'data': data}), rgb)


@pytest.mark.parametrize('encoding, match', [('yuv422', 'unsupported image encoding'),
                                             ('bayer_rggb8', 'unsupported image encoding'),
                                             ('32FC1', 'unsupported')])
def test_unsupported_encodings_are_named(rgb, encoding, match):
    with pytest.raises(InputError, match=match) as err:
        decode_raw(encoding, **_raw(rgb, 3))
    assert encoding in str(err.value) and 'rgb8' in str(err.value)


def test_malformed_raw_images_are_refused(rgb):
    fields = _raw(rgb, 3)
    with pytest.raises(InputError, match='bytes, expected'):
        decode_raw('rgb8', **{**fields, 'data': fields['data'][:-1]})
    with pytest.raises(InputError, match='step'):
        decode_raw('rgb8', **{**fields, 'step': 10})
    with pytest.raises(InputError, match='empty'):
        decode_raw('rgb8', **{**fields, 'height': 0})


@pytest.mark.parametrize('fmt', ['rgb8; png compressed bgr8', 'png', ''])
def test_png_is_lossless(rgb, fmt):
    ok, png = cv2.imencode('.png', cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert ok
    np.testing.assert_array_equal(decode_compressed(fmt, png.tobytes()), rgb)


def test_png_mono_and_16_bit(rgb):
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    ok, png = cv2.imencode('.png', gray)
    np.testing.assert_array_equal(decode_compressed('mono8; png compressed mono8', png)[:, :, 1], gray)
    ok, png16 = cv2.imencode('.png', gray.astype(np.uint16) * 256)
    np.testing.assert_array_equal(decode_compressed('mono16; png compressed mono16', png16)[:, :, 2], gray)


def test_jpeg_decodes_to_rgb_order(rgb):
    ok, jpg = cv2.imencode('.jpg', cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
    out = decode_compressed('bgr8; jpeg compressed bgr8', array.array('B', jpg.tobytes()))
    assert out.shape == rgb.shape
    patch = out[8:17, 13:27].reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(patch, (250, 20, 30), atol=6)       # red stays red: not swapped to BGR


@pytest.mark.parametrize('fmt, data, match', [
    ('16UC1; compressedDepth png', b'\x89PNG\r\n\x1a\n', 'compressedDepth'),
    ('theora', b'\x00\x01', 'unsupported compressed image format'),
    ('jpeg', b'', 'no data'),
    ('jpeg', b'\xff\xd8\xff\x00garbage', 'could not be decoded'),
])
def test_bad_compressed_images_are_named(fmt, data, match):
    with pytest.raises(InputError, match=match):
        decode_compressed(fmt, data)


def test_to_gray_refuses_other_shapes():
    with pytest.raises(InputError, match='shape'):
        to_gray(np.zeros((4, 4, 2), np.uint8))
