#!/usr/bin/env python3
# The logged heading change between consecutive photos vs the images' own rotation (SIFT +
# RANSAC homography at half size, independent of vouch).
import cv2, numpy as np, csv, math, statistics, sys
d=sys.argv[1]
rows=list(csv.DictReader(open(d+'/frames.csv')))
sift=cv2.SIFT_create(2000)
feats=[]
for r in rows:
    A=cv2.imread(d+'/images/'+r['file'],0); sA=cv2.resize(A,None,fx=0.5,fy=0.5)
    feats.append(sift.detectAndCompute(sA,None))
diffs=[]
for i in range(len(rows)-1):
    (ka,da),(kb,db)=feats[i],feats[i+1]
    if da is None or db is None: continue
    m=[x for x in cv2.BFMatcher().knnMatch(da,db,k=2) if len(x)==2]
    good=[x for x,y in m if x.distance<0.8*y.distance]
    if len(good)<10: continue
    H,mask=cv2.findHomography(np.float32([ka[x.queryIdx].pt for x in good]),np.float32([kb[x.trainIdx].pt for x in good]),cv2.RANSAC,3.0,maxIters=5000)
    if H is None or mask.sum()<30: continue
    rot=math.degrees(math.atan2(H[1,0],H[0,0]))
    dy=(float(rows[i+1]['flight_yaw_deg'])-float(rows[i]['flight_yaw_deg'])+180)%360-180
    diffs.append(((-rot)-dy+180)%360-180)
a=sorted(abs(x) for x in diffs)
print('pairs with a reliable image rotation (>= 30 SIFT inliers):',len(diffs))
print('|image rotation - logged heading change|: median %.1f deg, p90 %.1f deg, rms %.1f deg'%(statistics.median(a),a[int(0.9*(len(a)-1))],math.sqrt(sum(x*x for x in diffs)/len(diffs))))
