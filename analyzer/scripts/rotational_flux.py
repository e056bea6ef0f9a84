#!/usr/bin/env python3
# Part of grainflow: an independent (numpy) check of the analyzer's fluctuation-energy budget; see analyzer/README.md, Validation.
"""Independent check of the fluctuation-energy budget of a recorded run, with
the rotational (spin) part of the contact energy flux that the paper's budget
leaves out and the analyzer reports beside it (q_y_spin, diffusion_spin).

Reads an MCAP recording (frames with index >= START, every STRIDE-th),
coarse-grains like analyzer/README.md (planes every 0.2 d, 11-plane triangular
bins 2 d wide, per-volume [f] and per-mass {f}), and prints per bin:
  chi, q_con (translational contact flux, the analyzer's q_y_contact),
  q_rot = -[sum_c F.(w' x l) l_y / V]  (work of contact forces on the grains'
  spin fluctuations, carried through the contact network),
  D_rot = -d q_rot/dy, and the exchange X = [sum_c F.(w' x l)/V].
Usage: rotflux.py RUN.mcap PROFILES.json START STRIDE
"""
import json, sys
import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

DT = {5: "<u4", 8: "<f8"}
def unpack(msg):
    names, formats, offsets = [], [], []
    for f in msg.fields:
        names.append(f.name); b = DT[f.type]
        formats.append(b if f.count == 1 else (b, (f.count,))); offsets.append(f.offset)
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.stride})
    return np.frombuffer(msg.data, dtype=dt, count=msg.count)

path, prof, start, stride = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
P = json.load(open(prof))
d = P["summary"]["mean_diameter"]; A = P["summary"]["plane_size"]
yb = np.array([b["y"] for b in P["bins"]])
h = 0.2 * d
ks = np.arange(-5, 6); w = (6 - np.abs(ks)) / 36.0
planes = (yb[:, None] + ks[None, :] * h).ravel()

frames = {}
with open(path, "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    for schema, ch, m, msg in r.iter_decoded_messages(topics=["/grainflow/grains", "/grainflow/contacts"]):
        fi = msg.frame_index
        if fi < start or (fi - start) % stride: continue
        frames.setdefault(fi, {})["g" if ch.topic.endswith("grains") else "c"] = unpack(msg).copy()
frames = [frames[k] for k in sorted(frames) if len(frames[k]) == 2]
print(f"{len(frames)} frames", file=sys.stderr)

def overlaps(g):
    y = g["position"][:, 1]; rr = g["radius"]
    dy = planes[None, :] - y[:, None]
    return np.where(np.abs(dy) < rr[:, None], np.pi * (rr[:, None] ** 2 - dy ** 2), 0.0)

def free(g): return g["kind"] == 0

def per_mass_bins(S, f):
    num = f.T @ S if f.ndim == 2 else f @ S
    den = S.sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = num / den
    ok = den > 0
    ratio = np.where(ok, ratio, 0.0).reshape(ratio.shape[:-1] + (len(yb), 11))
    wk = np.where(ok.reshape(len(yb), 11), w, 0.0)
    return (ratio * wk).sum(-1) / wk.sum(-1)

# pass 1: ensemble mean velocity and spin profiles (mean of the frames' bin values)
U = np.zeros((3, len(yb))); W = np.zeros((3, len(yb)))
for fr in frames:
    g = fr["g"][free(fr["g"])]; S = overlaps(g)
    U += per_mass_bins(S, g["velocity"]); W += per_mass_bins(S, g["angular_velocity"])
U /= len(frames); W /= len(frames)

def interp(prof, y): return np.stack([np.interp(y, yb, prof[i]) for i in range(3)], 1)

acc = {k: np.zeros(len(yb)) for k in ("chi", "qcon", "qrot", "X")}
for fr in frames:
    g, c = fr["g"], fr["c"]
    idx = np.full(int(g["id"].max()) + 1, -1); idx[g["id"]] = np.arange(len(g))
    fmask = free(g)
    up = g["velocity"] - interp(U, g["position"][:, 1]); wp = g["angular_velocity"] - interp(W, g["position"][:, 1])
    V = 4.0 / 3.0 * np.pi * g["radius"] ** 3
    n = len(g); chi = np.zeros(n); qcon = np.zeros(n); qrot = np.zeros(n); X = np.zeros(n)
    gi, gj = idx[c["i"]], idx[c["j"]]
    F = c["force"]
    for side, gg, Fs, l in ((0, gi, F, c["branch_i"]), (1, gj, -F, c["branch_j"])):
        other = gj if side == 0 else gi
        share = np.where(fmask[other], 0.5, 1.0)  # all of chi_c for a contact with a plate grain
        np.add.at(chi, gg, share * c["dissipation"])
        np.add.at(qcon, gg, -(Fs * up[gg]).sum(1) * l[:, 1])
        pw = (Fs * np.cross(wp[gg], l)).sum(1)
        np.add.at(qrot, gg, -pw * l[:, 1]); np.add.at(X, gg, pw)
    S = overlaps(g[fmask])
    for k, v in (("chi", chi), ("qcon", qcon), ("qrot", qrot), ("X", X)):
        dens = (v[fmask] / V[fmask]) @ S / A
        acc[k] += dens.reshape(len(yb), 11) @ w
for k in acc: acc[k] /= len(frames)
ddy = lambda q: -np.gradient(q, yb, edge_order=2)
Dcon, Drot = ddy(acc["qcon"]), ddy(acc["qrot"])
print(" y    bulk chi/an  qcon/an  qrot/an  R_an/chi  Drot/chi  X/chi  (R_an+Drot)/chi")
for i, b in enumerate(P["bins"]):
    if not b["inside_gap"]: continue
    ch = acc["chi"][i]
    qs = b.get("q_y_spin")
    qrot_an = acc["qrot"][i] / qs if qs else float("nan")
    print(f"{b['y']:5.2f} {int(b['bulk'])} {ch/b['chi']:6.3f} {acc['qcon'][i]/b['q_y_contact']:7.3f} {qrot_an:7.3f} {b['residual']/b['chi']:+7.3f} {Drot[i]/ch:+7.3f} {acc['X'][i]/ch:+7.3f} {(b['residual']/b['chi'] + Drot[i]/ch):+7.3f}")
bulk = np.array([b["bulk"] for b in P["bins"]])
R = np.array([b["residual"] or 0 for b in P["bins"]]); C = np.array([b["chi"] for b in P["bins"]])
print(f"bulk integrated: R/chi {R[bulk].sum()/C[bulk].sum():+.3f}  Drot/chi {Drot[bulk].sum()/acc['chi'][bulk].sum():+.3f}  X/chi {acc['X'][bulk].sum()/acc['chi'][bulk].sum():+.3f}")
