"""Picking-point error of `pepper track --sequence` output against the sequence's ground truth.

Usage: python tools/tracking/picking_point_error.py SEQ_DIR TRACKS_CSV   (needs numpy)

Per occlusion level: the error of every stable smoothed point to the true junction (camera
frame), and the share inside the simulated jaws' capture box (|x| < 9.5, |y| < 8, |z| < 10 mm:
the 25 mm opening less a 6 mm peduncle, the jaw half height, the depth tolerance).
A measurement tool, not on the runtime path.
"""
import json,csv,sys,numpy as np
seq=sys.argv[1]; trf=sys.argv[2]
truth={}
for l in open(f'{seq}/gt/truth.jsonl'):
    d=json.loads(l); truth[d['frame']]=d['fruits']
err={}
for r in csv.DictReader(open(trf)):
    if not r['smoothed_x_mm'] or r['stable']!='1': continue
    f=int(r['frame']); x,y,w,h=[float(r[k]) for k in ('x_px','y_px','w_px','h_px')]
    cx,cy=x+w/2,y+h/2
    best=None
    for t in truth.get(f,[]):
        b=t['box_px']; d=((b[0]+b[2])/2-cx)**2+((b[1]+b[3])/2-cy)**2
        if best is None or d<best[0]: best=(d,t)
    if best is None or best[0]>400: continue
    t=best[1]; p=np.array([float(r[k]) for k in ('smoothed_x_mm','smoothed_y_mm','smoothed_z_mm')])
    e=p-np.array(t['junction_camera_mm'])
    err.setdefault(t['occlusion_level'],[]).append(e)
# Nearest rank (numpy's inverted_cdf), the definition of pepper_shared_types::stats.
def pct(v,q): return float(np.percentile(v,q,method='inverted_cdf'))
allv=[]
for k,v in err.items():
    a=np.array(v); n=np.linalg.norm(a,axis=1); allv+=list(n)
    print(k,len(a),"median |e| %.1f p95 %.1f  median dz %.1f  within (x<9.5,y<8,z<10) %.2f"%(pct(n,50),pct(n,95),pct(a[:,2],50),np.mean((abs(a[:,0])<9.5)&(abs(a[:,1])<8)&(abs(a[:,2])<10))))
print("all median %.1f p95 %.1f"%(pct(allv,50),pct(allv,95)))
