import collections,statistics,sys
d=collections.defaultdict(lambda: [0,0,0,0]); t=collections.defaultdict(list)
cur=None
for l in open(sys.argv[1]):
    f=l.split()
    if not f: continue
    if f[0]=='STEP': cur=int(f[1]); t[cur].append(float(f[2]))
    elif f[0]=='REP' and cur is not None:
        a=d[cur]; a[0]+=1; a[1]+=int(f[2]); a[2]+=int(f[3]); a[3]+=int(f[4])
tot=0
for i in sorted(d, reverse=True):
    n,scp,it,fb=d[i]; m=statistics.mean(t[i]); tot+=m
    print(i, 'ms %.3f'%m, 'scp %.2f'%(scp/n), 'qp %.1f'%(it/n), 'fb %d'%fb)
print('total', round(tot,3))
