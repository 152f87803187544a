import sys, statistics as st
ev=[l.split() for l in open(sys.argv[1]) if l.startswith('PROBE ')]
ev=[(t,int(n)) for _,t,n in ev]
steps=[]; cur=None
for t,n in ev:
    if t=='sim_pub0':
        cur={}; steps.append(cur)
    if cur is not None and t not in cur: cur[t]=n
pairs=[('sim_pub0','sim_pub'),('sim_pub','relay_in'),('relay_in','relay_out'),('relay_out','smp_state'),('sim_pub0','trk_in'),('trk_in','trk_out'),('trk_out','smp_fc'),('sim_pub0','plan_start'),('plan_start','plan_end'),('plan_end','plan_out'),('plan_end','edge_plan'),('edge_plan','edge_cmd0'),('edge_cmd0','edge_cmd'),('edge_cmd0','sim_cmd'),('relay_out','edge_state'),('trk_out','edge_fc'),('sim_pub0','sim_cmd')]
for a,b in pairs:
    v=[(s[b]-s[a])/1e6 for s in steps[1:] if a in s and b in s]
    if v: print(f"{a:>10} -> {b:<10} n={len(v):3d} median {st.median(v):.3f} ms mean {st.mean(v):.3f}")
# last of smp_state/smp_fc before plan_start
v=[(s['plan_start']-max(s['smp_state'],s['smp_fc']))/1e6 for s in steps[1:] if all(k in s for k in ('plan_start','smp_state','smp_fc'))]
print('max(smp_state,smp_fc) -> plan_start', st.median(v))
v=[(s['edge_cmd0']-max(s['edge_plan'],s.get('edge_state',0),s.get('edge_fc',0)))/1e6 for s in steps[1:] if 'edge_cmd0' in s and 'edge_plan' in s]
print('edge last input -> cmd0', st.median(v))
